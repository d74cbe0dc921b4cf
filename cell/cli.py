"""The `cell` command line: one subcommand per user task; human summary by default, `--json` for machines.

A failure exits non-zero with a one-line reason first.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cell import cli_vision, remote
from cell.cli_output import print_json
from cell.errors import CellError, user_errors
from cell.progress import StageLog

DEMO_CELL = Path(__file__).resolve().parent / "assets" / "demo_cell.yaml"


def cmd_info(args) -> int:
    from cell.info import cell_info, format_info
    from cell.build import Cell

    info = cell_info(Cell.load(args.cell))
    print_json(info) if args.json else print(format_info(info))
    return 0


def cmd_demo(args) -> int:
    from cell.demo import run_demo

    return run_demo(out_dir=Path(args.out) if args.out else None, as_json=args.json, backend=args.backend)


def cmd_candidates(args) -> int:
    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner.accessible import GraspAccessibility
    from planner.assembly import plan_assembly_level
    from planner.assembly_report import format_table

    progress = StageLog(enabled=False if args.json else None)
    cell = Cell.load(args.cell)
    if len(cell.part_names) > 2:     # three or more parts: the sequence level's orders
        from cell.sequence_report import format_sequence_report, sequence_report
        with progress.working("candidates", "assembly orders of the parts"):
            report = sequence_report(cell)
        print_json(report) if args.json else print(format_sequence_report(report))
        return 0
    with progress.working("candidates", "placements and grasps of the parts"):
        problem = build_problem(cell)
    opts = planner_options(cell)
    access = GraspAccessibility(cell.robot, cell.world, cell.q_rest, opts.access_settings())
    with progress.working("candidates", "assembly candidates and their accessible grasps"):
        level = plan_assembly_level(problem.parts, problem.X_AB, cell.robot, cell.world, problem.grasps,
                                    opts.assembly_settings(cell.q_rest), access=access,
                                    cache=problem.level_cache)
    progress.say("candidates", f"{len(level.candidates)} candidates")
    if args.png:
        from cell.pictures import candidates_picture
        with progress.working("picture", f"drawing {args.png}"):
            candidates_picture(cell, level, args.png)
    if args.json:
        print_json(level.report)
    else:
        print(format_table(level.report))
        if args.png:
            print(f"picture: {args.png}")
    return 0


def _check_output_file(flag: str, value: str | None) -> None:
    """Refuse an output path that is a folder or lies in a folder that does not exist."""
    if value is None:
        return
    path = Path(value)
    if path.is_dir():
        example = path / ("plan.json" if flag == "--out" else "plan.png")
        raise CellError(f"{flag} {path} is a folder; give a file name, e.g. {example}")
    if not path.parent.is_dir():
        raise CellError(f"{flag} {path}: the folder {path.parent} does not exist")


def cmd_plan(args) -> int:
    """Plan; every outcome prints a result (JSON with --json): exit 0 solved, 1 infeasible/timeout, 2 bad input."""
    from cell.build import Cell
    from cell.planning import format_plan_summary, plan_cell, plan_summary, time_and_check

    progress = StageLog(enabled=False if args.json else None)
    try:
        for flag, value in (("--out", args.out), ("--png", args.png)):
            _check_output_file(flag, value)          # before minutes of planning, not after
        cell = Cell.load(args.cell)
        poses = None
        if args.scene:
            from cell.vision import open_source, perceive
            with progress.working("perceive", f"finding the parts in {args.scene}"):
                found = perceive(cell, open_source(cell, args.scene))
            missing = {n: p.reason for n, p in found.items() if p.X_WP is None}
            if missing:
                raise CellError("parts not found in the scene: " + "; ".join(f"{n}: {r}" for n, r in missing.items()))
            poses = {n: p.X_WP for n, p in found.items()}
        with progress.working("plan", "planning (candidates, grasps, regrasp graph, motions)"):
            plan = plan_cell(cell, initial_poses=poses, time_limit_s=args.time_limit,
                             handover=False if args.no_handover else None)
    except user_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        if args.json:
            print_json({"summary": {"status": "invalid_input", "reason": str(exc)}, "plan": None})
        return 2
    progress.say("plan", f"{plan.status.value}: {plan.reason}")
    report = timed = None
    if plan.solved:
        with progress.working("time", "timing" + (" and checking every sample" if args.check else "")):
            timed, report = time_and_check(cell, plan, check=args.check)
    if args.out:
        from cell.provenance import save_plan

        save_plan(plan, args.out, cell, args.time_limit, False if args.no_handover else None)
    if args.png:
        if plan.solved:
            from cell.pictures import plan_storyboard
            with progress.working("picture", f"drawing the storyboard {args.png}"):
                plan_storyboard(cell, plan, args.png)
        else:
            from cell.failure_picture import render_failure
            from cell.planning import build_problem
            with progress.working("picture", f"drawing the failure picture {args.png}"):
                render_failure(cell, plan, args.png, grasps=build_problem(cell, poses).grasps)
    if args.plot and plan.solved:
        from cell.timing_plot import timing_plot
        with progress.working("picture", f"drawing the timing plot {args.plot}"):
            timing_plot(cell, plan, args.plot, timed)
    summary = plan_summary(plan)
    if report is not None:
        summary["check"] = "passed" if report.ok else [str(v) for v in report.violations]
    # a failure's one-line reason comes first on stderr, before the summary on stdout
    if not plan.solved:
        print(f"error: {plan.status.value}: {plan.reason}", file=sys.stderr)
    elif report is not None and not report.ok:
        first = str(report.violations[0]) if report.violations else "no reason given"
        print(f"error: the timed plan failed the check ({len(report.violations)} violations): {first}",
              file=sys.stderr)
    if args.json:
        print_json({"summary": summary, "plan": plan.to_dict()})
    else:
        print(format_plan_summary(summary))
        if report is not None:
            print("  check: " + ("every timed sample inside the limits and collision-free" if report.ok else
                                 "FAILED\n    " + "\n    ".join(str(v) for v in report.violations[:10])))
        if args.out:
            print(f"  plan written to {args.out}")
        if args.png:
            print(f"  {'storyboard' if plan.solved else 'failure picture'}: {args.png}")
        if args.plot and plan.solved:
            print(f"  timing plot: {args.plot}")
    if args.view and plan.solved:
        from cell.scene3d import CellScene
        from cell.view.timeline import plan_timeline

        scene = CellScene(cell)
        _serve_view(scene, plan_timeline(scene, plan, timed), args.port, args.view_seconds)
    if plan.status.value == "invalid_input":
        return 2
    return 0 if plan.solved and (report is None or report.ok) else 1


def cmd_run(args) -> int:
    from cell.build import Cell
    from cell.robot_link import connect_driver
    from cell.runlog import RunLog
    from cell.workflow import run_cell

    cell = Cell.load(args.cell)
    scene = None
    if args.source or (cell.config.perception is not None and cell.config.perception.source is not None):
        from cell.vision import open_source
        scene = open_source(cell, args.source)
    # beside the cell file, like `cell serve`: a run's log does not depend on where the command was typed
    log_path = Path(args.log) if args.log else cell.path.parent / "runs" / f"{cell.config.cell_id}-{_stamp()}.mcap"
    say = None if args.json else (lambda stage, message, data: print(f"{stage:<8} {message}", file=sys.stderr))
    from cell.closed_loop import loop_camera

    look = loop_camera(cell, args.source)      # assembly.closed_loop: look again before each pick
    with RunLog(log_path, {"cell": str(cell.path)}) as log:
        driver = None if args.dry_run else connect_driver(cell)
        try:
            # the bridge runs elsewhere (`cell bridge`, maybe with its own --time-factor): unknown unless given
            outcome = run_cell(cell, driver, runlog=log, scene=scene, plan_file=args.plan, dry_run=args.dry_run,
                               on_event=say, time_factor=args.time_factor, look=look)
        finally:
            if driver is not None:
                driver.disconnect()
    if args.save_plan and outcome.plan is not None:
        from cell.provenance import save_plan

        save_plan(outcome.plan, args.save_plan, cell)
    result = {**outcome.to_dict(), "run_log": str(log_path)}
    if args.json:
        print_json(result)
    else:
        print(f"run {outcome.status} at stage {outcome.stage}: {outcome.message}")
        print(f"  run log: {log_path}")
    if not outcome.ok:
        print(f"error: {outcome.stage}: {outcome.message}", file=sys.stderr)
        return 1
    return 0


def cmd_bridge(args) -> int:
    from cell.build import Cell
    from cell.robot_link import bridge_argv
    from drivers.bridge import main as bridge_main

    cell = Cell.load(args.cell)
    return bridge_main(bridge_argv(cell, args.backend, args.time_factor, listen=args.listen,
                                   zenoh_config=args.zenoh_config))


MCAP_MAGIC = b"\x89MCAP0\r\n"    # the first 8 bytes of every MCAP file


def cmd_view(args) -> int:
    from cell.view import load_timeline

    if args.live and Path(args.target).suffix.lower() not in (".yaml", ".yml"):
        raise CellError(f"view --live shows the robot of a cell file; {args.target} is not a .yaml cell file")
    scene, timeline = load_timeline(args.target, args.cell)
    return _serve_view(scene, timeline, args.port, args.seconds, live=args.live)


def _serve_view(scene, timeline, port: int, seconds: float | None, live: bool = False) -> int:
    from cell.view import open_viewer
    from cell.view.server import LiveFeed, serve_until

    with open_viewer(scene, timeline, port=port) as viewer:
        feed = LiveFeed(viewer).start() if live else None
        what = "live robot state from the bridge" if live else timeline.title
        print(f"viewer: {viewer.url}  ({what}; Ctrl-C to stop)", flush=True)
        try:
            serve_until(viewer, seconds)
        finally:
            if feed is not None:
                feed.stop()
    return 0


def cmd_replay(args) -> int:
    from cell.replay import format_story, replay_story

    path = Path(args.log)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise CellError(f"run log {path} cannot be read: {exc.strerror or exc}") from exc
    if head != MCAP_MAGIC:
        raise CellError(f"{path} is not an MCAP file ({'empty' if not head else 'no MCAP magic at its start'}); "
                        "give a run log written by cell run/demo/serve")
    story = replay_story(path)
    print_json(story) if args.json else print(format_story(story))
    return 0


def _stamp() -> str:
    from datetime import datetime

    return datetime.now().strftime("%Y%m%d-%H%M%S")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cell", description="Two-part assembly cell for a Kawada Nextage Open.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log diagnostics to stderr")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="teach-then-run on the bundled demo cell")
    p.add_argument("--out", help="folder for the run log and pictures (default: a new folder under ./demo-out)")
    p.add_argument("--backend", choices=["mock", "sim"], default="mock",
                   help="mock: recorded camera data, kinematic robot; sim: MuJoCo physics, camera rendering the sim, "
                        "closed loop")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("info", help="what a cell file describes")
    p.add_argument("cell", help="path to the cell YAML")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("candidates", help="assembly level: candidates and why each was rejected")
    p.add_argument("cell")
    p.add_argument("--json", action="store_true")
    p.add_argument("--png", help="draw the candidates into this PNG file")
    p.set_defaults(func=cmd_candidates)

    p = sub.add_parser("plan", help="integrated plan from the cell's initial poses (or a recorded scene)")
    p.add_argument("cell")
    p.add_argument("--scene", help="perceive the initial poses from this source instead: an MCAP file, a folder "
                                   "of images, a camera index or URL, or `synthetic`")
    p.add_argument("--out", help="write the plan JSON here")
    p.add_argument("--check", action="store_true", help="validate the timed plan densely (limits, collisions)")
    p.add_argument("--png", help="write a storyboard PNG of the plan (of a failure: the blocking part and grasps)")
    p.add_argument("--plot", help="write a timing plot PNG: joint positions, velocities, accelerations vs limits")
    p.add_argument("--view", action="store_true", help="open the plan in the 3-D viewer (prints its URL)")
    p.add_argument("--port", type=int, default=8080, help="viewer port on 127.0.0.1 (0: any free port)")
    p.add_argument("--view-seconds", type=float, default=None, help="stop the viewer after this long (default: Ctrl-C)")
    p.add_argument("--time-limit", type=float, default=None, help="planning time limit [s]")
    p.add_argument("--no-handover", action="store_true",
                   help="never pass a part between the hands (overrides planning.handover of the cell file)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("run", help="perceive, plan, time and execute on the cell's robot bridge")
    p.add_argument("cell")
    p.add_argument("--source", help="camera source for the parts' initial poses (default: the cell file's)")
    p.add_argument("--plan", help="execute this saved plan (refused if the robot or the parts moved; without a "
                                  "source the parts are compared with the cell file's initial poses)")
    p.add_argument("--dry-run", action="store_true", help="everything but execution")
    p.add_argument("--save-plan", help="write the plan JSON here")
    p.add_argument("--log", help="run log MCAP path (default: runs/<cell>-<time>.mcap beside the cell file)")
    p.add_argument("--time-factor", type=float, default=None,
                   help="the bridge's time factor, if known (default: unknown; step timeouts are then generous)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("bridge", help="the robot-side bridge process (mock, MuJoCo sim or the real Nextage)")
    p.add_argument("cell")
    p.add_argument("--backend", choices=["mock", "sim", "nextage"], default=None)
    p.add_argument("--time-factor", type=float, default=None, help="mock, sim: simulated seconds per wall second "
                                                                      "(sim default: as fast as possible)")
    p.add_argument("--listen", help="endpoint to listen on (default: driver.zenoh.bridge_endpoint of the cell file)")
    p.add_argument("--zenoh-config", help="deployment zenoh config (JSON5), merged onto the loopback defaults "
                                          "(default: driver.zenoh.bridge_config_file)")
    p.set_defaults(func=cmd_bridge)

    p = sub.add_parser("view", help="3-D viewer in the browser: a cell, a saved plan or a run log")
    p.add_argument("target", help="a cell YAML, a plan JSON (`cell plan --out`) or a run log MCAP")
    p.add_argument("--cell", help="the cell the plan or run log belongs to (default: the demo cell / the log's)")
    p.add_argument("--port", type=int, default=8080, help="port on 127.0.0.1 (0: any free port)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this many seconds (default: Ctrl-C)")
    p.add_argument("--live", action="store_true", help="a cell file: stream the robot's state from its bridge")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("replay", help="print the story of a run log")
    p.add_argument("log")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_replay)

    cli_vision.register(sub)
    remote.register(sub)
    remote.register_serve(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The `cell` command; with argv None (the process's own command line) a zenoh close still waiting for a frozen
    peer cannot delay the process's exit."""
    code = _main(argv)
    zenoh_config = sys.modules.get("drivers.zenoh_config")      # loaded only by commands that opened a session
    return code if argv is not None or zenoh_config is None else zenoh_config.exit_process(code)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("toppra").setLevel(logging.WARNING)   # toppra logs every solve at INFO, even with --verbose
    try:
        return int(args.func(args) or 0)
    except user_errors() as exc:   # ours and the libraries' typed errors (subclasses too), in one line
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
