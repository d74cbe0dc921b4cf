"""Introspection of the assembly level: every candidate with its verdict, reason and grasp counts per test.

`build_report(candidates)` gives a JSON-serialisable dict (like the paper's Figs. 3, 4 and 8 in numbers);
`format_table(report)` renders it as a plain-text table for the CLI. Candidates are duck-typed
(`planner.assembly.Candidate`) so this module imports nothing else of the planner.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

REASON_TEXT = {
    "accepted": "accepted",
    "collides_with_table": "collides with the table / an obstacle",
    "unstable": "unstable",
    "insertion_blocked": "insertion blocked",
    "no_grasp_at_base_goal": "no accessible grasp at the base goal",
    "no_grasp_at_assembled_pose": "no accessible grasp at the assembled pose",
    "no_grasp_at_retracted_pose": "no accessible grasp at the retracted pose",
    "no_grasp_along_insertion": "no grasp holds along the insertion line",
}


def _pose(X: np.ndarray) -> list[list[float]]:
    return np.round(np.asarray(X, float), 6).tolist()


def build_report(candidates: list) -> dict:
    """Plain dict: per candidate the triple of poses, the phase-1 checks, the verdict and per-pose grasp counts."""
    rows = []
    for c in candidates:
        grasps = {}
        for key in ("base_goal", "assembled", "retracted", "insertion"):
            value = getattr(c, key)
            grasps[key] = None if value is None else value.summary()
        rows.append({
            "index": c.index, "base": c.base, "other": c.other, "placement_id": c.placement_id,
            "verdict": "accepted" if c.accepted else "rejected", "reason": c.reason.value,
            "reason_text": REASON_TEXT[c.reason.value], "detail": c.detail, "checks": dict(c.checks),
            "poses": {"X_WA": _pose(c.X_WA), "X_WB": _pose(c.X_WB), "X_WB_retracted": _pose(c.X_WB_retracted)},
            "grasps": grasps,
        })
    reasons = Counter(r["reason"] for r in rows)
    return {"candidates": rows,
            "summary": {"total": len(rows), "accepted": reasons.get("accepted", 0),
                        "by_reason": dict(sorted(reasons.items()))}}


def _counts(summary: dict | None, kind: str, unit: str) -> str:
    if summary is None:
        return "-"
    removed = " ".join(f"{k}={v}" for k, v in summary["removed"].items() if v)
    n = summary[kind][unit]
    return f"{summary['input']}→{n}" + (f" ({removed})" if removed else "")


def format_table(report: dict) -> str:
    """Fixed-width text table of a report from `build_report`."""
    head = (f"{'#':>2} {'base':<8} {'pl':>2} {'verdict':<8} {'reason':<42} "
            "grasps in→out (insertion: grasp-arm pairs), removed by test")
    lines = [head, "-" * len(head)]
    for r in report["candidates"]:
        lines.append(f"{r['index']:>2} {r['base']:<8} {r['placement_id']:>2} {r['verdict']:<8} "
                     f"{r['reason_text']:<42} {r['detail']}")
        g = r["grasps"]
        for key, kind, unit in (("base_goal", "accessible", "any"), ("assembled", "accessible", "any"),
                                ("retracted", "accessible", "any"), ("insertion", "usable", "pairs")):
            if g[key] is not None:
                lines.append(f"{'':>24}{key:<10} {_counts(g[key], kind, unit)}")
    s = report["summary"]
    lines.append(f"{s['accepted']} of {s['total']} candidates accepted; by reason: "
                 + ", ".join(f"{k}={v}" for k, v in s["by_reason"].items()))
    return "\n".join(lines)
