"""The `cell` command line: one subcommand per user task; human summary by default, `--json` for machines.

A failure exits non-zero with a one-line reason first.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np

from cell.errors import CellError

DEMO_CELL = Path(__file__).resolve().parent / "assets" / "demo_cell.yaml"


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2, default=_json_default))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def cmd_info(args) -> int:
    from cell.info import cell_info, format_info
    from cell.build import Cell

    info = cell_info(Cell.load(args.cell))
    _print_json(info) if args.json else print(format_info(info))
    return 0


def cmd_demo(args) -> int:
    from cell.demo import run_demo

    return run_demo(out_dir=Path(args.out) if args.out else None, as_json=args.json)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cell", description="Two-part assembly cell for a Kawada Nextage Open.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log diagnostics to stderr")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="teach-then-run on the bundled demo cell")
    p.add_argument("--out", help="folder for the run log and pictures (default: a new folder under ./demo-out)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("info", help="what a cell file describes")
    p.add_argument("cell", help="path to the cell YAML")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_info)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except CellError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the libraries' own typed errors, reported in one line
        name = type(exc).__name__
        if name.endswith("Error") and type(exc).__module__.split(".")[0] in {"planner", "perception", "drivers", "calibration"}:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
