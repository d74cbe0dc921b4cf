"""The sequence level of a cell of three or more parts, for `cell candidates`: every order and why it was rejected."""

from __future__ import annotations

from cell.build import Cell
from cell.planning import planner_options
from planner.disassembly import assembly_sequences
from planner.sequence import sequence_settings


def sequence_report(cell: Cell) -> dict:
    """The executable orders (ranked) and the rejected ones with their reasons, as a JSON-ready dict."""
    level = assembly_sequences(cell.parts, cell.assembled_poses(), cell.world, sequence_settings(planner_options(cell)),
                               initial_poses=cell.initial_poses())
    return level.report()


def format_sequence_report(report: dict) -> str:
    """Plain text: one line per executable order, then one per rejected order."""
    lines = [f"{len(report['candidates'])} executable order(s), best first:"]
    for c in report["candidates"]:
        lines.append(f"  #{c['rank']} ({', '.join(c['order'])}) base {c['base']} placement {c['placement_id']}: "
                     f"{c['expected_regrasps']} regrasp(s) expected, stability margin {c['min_margin_mm']} mm, "
                     f"base {c['base_mass_kg']} kg")
    lines.append(f"{len(report['rejected'])} rejected:")
    for r in report["rejected"]:
        lines.append(f"  ({', '.join(r['order'])}) base {r['base']} placement {r['placement_id']}: {r['reason']}")
    return "\n".join(lines)
