"""`cell remote status|teach|plan|run|stop` — the bundled control client — and `cell serve CELL`.

The client speaks docs/protocol.md §4 over a zenoh session made by `drivers.zenoh_config`. teach/plan/run
follow the job's events until its result (Ctrl-C then asks the service to stop the job); `--no-wait` returns
once the job is accepted.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from cell.errors import CellError

if TYPE_CHECKING:
    import zenoh

# zenoh, pydantic (cell.control) and yaml are imported where used: `cell --help` imports this module
DEFAULT_SERVICE = "tcp/127.0.0.1:7448"


class RemoteCell:
    """Client of the control service of cell `cell_id` at `endpoint` (or a deployment zenoh config file)."""

    def __init__(self, cell_id: str, endpoint: str = DEFAULT_SERVICE, zenoh_config_file: str | None = None,
                 timeout_s: float = 3.0) -> None:
        from cell import control as c

        self.keys = c.ControlKeys(cell_id)
        self.endpoint, self.config_file, self.timeout_s = endpoint, zenoh_config_file, timeout_s
        self._session: zenoh.Session | None = None
        self._sub = None
        self._events: list[dict] = []
        self._cond = threading.Condition()

    def __enter__(self) -> "RemoteCell":
        from drivers.zenoh_config import DEFAULT_LEASE_MS, open_session, session_config

        conf = session_config([], [self.endpoint], DEFAULT_LEASE_MS, self.config_file)
        self._session = open_session(conf, require_loopback=not self.config_file)
        # subscribed before any command is sent: the command's events travel after this declaration
        self._sub = self._session.declare_subscriber(self.keys.events, self._on_event)
        return self

    def __exit__(self, *exc: object) -> None:
        from drivers.zenoh_config import teardown

        teardown(self._session, [self._sub] if self._sub is not None else [])
        self._session = self._sub = None

    def _on_event(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self._events.append(json.loads(sample.payload.to_bytes()))
            self._cond.notify_all()

    def _ask(self, name: str, body: dict | None = None) -> dict:
        import zenoh

        key = self.keys.command(name)
        deadline = time.monotonic() + self.timeout_s
        while True:                               # right after opening, the link may still be coming up
            replies = list(self._session.get(key, payload=json.dumps({"version": 1, **(body or {})}).encode(),
                                             encoding=zenoh.Encoding.APPLICATION_JSON, timeout=self.timeout_s))
            for r in replies:
                if r.ok is None:
                    raise CellError(f"{key}: the service replied with an error: {r.err.payload.to_bytes()!r}")
                return json.loads(r.ok.payload.to_bytes())
            if time.monotonic() > deadline:
                raise CellError(f"no control service for cell {self.keys.cell_id!r} at "
                                f"{self.config_file or self.endpoint} (is `cell serve CELL` running there?)")
            time.sleep(0.05)

    def status(self) -> dict:
        """The StatusReply as a dict."""
        return self._ask("status")

    def command(self, name: str, **request) -> dict:
        """Send teach/plan/run; the CommandReply as a dict."""
        return self._ask(name, {k: v for k, v in request.items() if v is not None})

    def stop(self, reason: str = "") -> dict:
        """Stop whatever runs; the StopReply as a dict."""
        return self._ask("stop", {"reason": reason} if reason else {})

    def follow(self, job_id: str, on_event=None, timeout_s: float = 3600.0) -> dict:
        """Wait for job `job_id`'s result (JobResult dict), passing each of its events to on_event."""
        seen, deadline, next_poll = 0, time.monotonic() + timeout_s, time.monotonic() + 1.0
        while time.monotonic() < deadline:
            with self._cond:
                self._cond.wait_for(lambda: len(self._events) > seen, timeout=0.2)
                fresh, seen = self._events[seen:], len(self._events)
            for ev in fresh:
                if ev.get("job_id") != job_id:
                    continue
                if on_event is not None:
                    on_event(ev)
                if ev["kind"] == "result":
                    return ev["result"]
            if time.monotonic() > next_poll:      # an event can be lost: the result is also in status
                next_poll = time.monotonic() + 1.0
                last = self.status().get("last_result")
                if last and last["job_id"] == job_id:
                    return last
        raise CellError(f"job {job_id}: no result within {timeout_s} s")


# -- command line -------------------------------------------------------------------------------------------------
def _client(args) -> RemoteCell:
    cell_id, endpoint, config_file = args.cell_id, args.connect, None
    if args.cell:
        cell_id, cfg_endpoint, config_file = _cell_identity(Path(args.cell))
        cell_id, endpoint = args.cell_id or cell_id, endpoint or cfg_endpoint
    if not cell_id:
        raise CellError("give the cell: --cell CELL.yaml, or --cell-id ID (and --connect tcp/HOST:PORT)")
    return RemoteCell(cell_id, endpoint or DEFAULT_SERVICE, config_file, timeout_s=args.timeout)


def _cell_identity(path: Path) -> tuple[str, str, str | None]:
    """Cell id, service endpoint and zenoh config file from a cell file, read without its assets (the robot's
    URDF and meshes need not exist on the client's machine)."""
    import yaml

    try:
        raw = yaml.safe_load(path.read_text())
        z = (raw.get("driver") or {}).get("zenoh") or {}
        cell_id = raw["cell_id"]
    except (OSError, yaml.YAMLError, AttributeError, KeyError, TypeError) as exc:
        raise CellError(f"cannot read cell_id from cell file {path}: {exc}; give --cell-id instead") from exc
    config_file = z.get("client_config_file")
    if config_file and not Path(config_file).is_absolute():
        config_file = str((path.parent / config_file).resolve())
    return str(cell_id), z.get("service_endpoint", DEFAULT_SERVICE), config_file


def _show_event(ev: dict) -> None:
    step = f" [{ev['step']}/{ev['steps']}]" if ev.get("steps") else ""
    print(f"{ev['kind']:<8} {ev['stage']:<9}{step} {ev['message']}", file=sys.stderr, flush=True)


def format_status(s: dict) -> str:
    lines = [f"cell {s['cell_id']}: {s['state']}" + ("" if s["bridge_alive"] else " (robot bridge NOT alive)")]
    if s.get("running"):
        r = s["running"]
        age = (s["stamp_ns"] - r["since_ns"]) / 1e9
        lines.append(f"  running {r['command']} job {r['job_id']} for {age:.1f} s, stage {r['stage'] or 'starting'}"
                     + (", stopping" if r["stopping"] else ""))
    if s.get("last_result"):
        lr = s["last_result"]
        lines.append(f"  last: {lr['command']} job {lr['job_id']} {lr['status']}: {lr['message']}")
        lines.append(f"        run log {lr['run_log']}")
    lines.append(f"  robot bridge {'alive' if s['bridge_alive'] else 'not alive'}; run logs in {s['log_dir']}")
    return "\n".join(lines)


def cmd_remote(args) -> int:
    with _client(args) as rc:
        if args.action == "status":
            s = rc.status()
            print(json.dumps(s, indent=2) if args.json else format_status(s))
            return 0
        if args.action == "stop":
            r = rc.stop(args.reason)
            print(json.dumps(r, indent=2) if args.json else r["message"])
            return 0
        request = {"teach": lambda: {"source": args.source},
                   "plan": lambda: {"scene": args.scene, "time_limit_s": args.time_limit},
                   "run": lambda: {"scene": args.scene, "plan": _abs(args.plan), "dry_run": args.dry_run or None,
                                   "time_limit_s": args.time_limit}}[args.action]()
        reply = rc.command(args.action, **request)
        if reply["status"] != "accepted" or args.no_wait:
            print(json.dumps(reply, indent=2) if args.json else f"{reply['status']}: {reply['message']}")
            return 0 if reply["status"] == "accepted" else 1
        if not args.json:
            print(f"{args.action} job {reply['job_id']} accepted; run log {reply['run_log']}", file=sys.stderr)
        try:
            result = rc.follow(reply["job_id"], None if args.json else _show_event)
        except KeyboardInterrupt:
            print(f"stopping: {rc.stop('Ctrl-C in cell remote')['message']}", file=sys.stderr)
            result = rc.follow(reply["job_id"], None if args.json else _show_event, timeout_s=30.0)
        if args.json:
            print(json.dumps(result, indent=2))
        else:
            print(f"{result['command']} {result['status']}: {result['message']}")
            for key in ("run_log", "plan_file", "teach_file"):
                if result.get(key):
                    print(f"  {key.replace('_', ' ')}: {result[key]}")
        return 0 if result["status"] in ("done", "planned", "assembled") else 1


def _abs(path: str | None) -> str | None:
    return None if path is None else str(Path(path).resolve())


def register(subparsers) -> None:
    """Add `remote status|teach|plan|run|stop` to the `cell` command's subparsers."""
    import argparse

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--cell", help="cell YAML: gives the cell id and the service endpoint")
    common.add_argument("--cell-id", help="cell id (when no --cell is given)")
    common.add_argument("--connect", help=f"service endpoint (default: the cell's, else {DEFAULT_SERVICE})")
    common.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the service to answer")
    common.add_argument("--json", action="store_true", help="print the reply/result as JSON")
    p = subparsers.add_parser("remote", help="control a running `cell serve` over zenoh")
    acts = p.add_subparsers(dest="action", required=True)
    acts.add_parser("status", parents=[common], help="idle/busy, the last result, the bridge's liveliness")
    s = acts.add_parser("stop", parents=[common], help="stop the running job (robot safe stop)")
    s.add_argument("--reason", default="", help="recorded in the run log and the bridge's stopped event")
    for name, text in (("teach", "teach X_AB from a source"), ("plan", "perceive and plan (dry run)"),
                       ("run", "perceive, plan (or load --plan), time, check and execute")):
        a = acts.add_parser(name, parents=[common], help=text)
        a.add_argument("--no-wait", action="store_true", help="return once the job is accepted")
        if name == "teach":
            a.add_argument("--source", help="MCAP/folder/camera/synthetic on the service's machine")
            continue
        a.add_argument("--scene", help="perceive the parts from this source (default: the cell file's poses)")
        a.add_argument("--time-limit", type=float, help="planning time limit [s]")
        if name == "run":
            a.add_argument("--plan", help="execute this saved plan file (a path on the service's machine)")
            a.add_argument("--dry-run", action="store_true", help="everything but execution")
    p.set_defaults(func=cmd_remote)


# -- serve --------------------------------------------------------------------------------------------------------
def serve(cell_path: str | Path, listen: str | None = None, log_dir: str | Path | None = None,
          time_factor: float | None = None, ready: threading.Event | None = None,
          quit_event: threading.Event | None = None, data_dirs: tuple[str, ...] = (),
          view_port: int | None = None) -> int:
    """Run the control service for a cell until SIGINT/SIGTERM (or `quit_event`); a running job is stopped.
    With `view_port`, the 3-D viewer runs beside it on 127.0.0.1 with the robot's state streamed live."""
    from cell.build import Cell
    from cell.service import CellService

    cell = Cell.load(cell_path)
    quit_event = quit_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: quit_event.set())
    with CellService(cell, listen=listen, log_dir=log_dir, time_factor=time_factor, data_dirs=data_dirs) as svc, \
            _live_viewer(cell, view_port) as viewer:
        print(f"serving cell {cell.config.cell_id} on {svc.listen} (robot bridge {svc.bridge}); "
              f"run logs in {svc.log_dir}; Ctrl-C to quit", file=sys.stderr, flush=True)
        if viewer is not None:
            print(f"viewer: {viewer.url} (live robot state)", file=sys.stderr, flush=True)
        if ready is not None:
            ready.set()
        while not quit_event.wait(0.5):
            pass
        print("shutting down: stopping any running job", file=sys.stderr, flush=True)
    return 0


@contextlib.contextmanager
def _live_viewer(cell, port: int | None):
    """The viewer of `cell` with the live robot state on 127.0.0.1:port, or nothing when port is None."""
    if port is None:
        yield None
        return
    from cell.scene3d import CellScene
    from cell.view import open_viewer
    from cell.view.server import LiveFeed
    from cell.view.timeline import static_timeline

    scene = CellScene(cell)
    with open_viewer(scene, static_timeline(scene, cell.initial_poses(), f"cell {cell.path.name}, live"),
                     port=port) as viewer:
        feed = LiveFeed(viewer).start()
        try:
            yield viewer
        finally:
            feed.stop()


def cmd_serve(args) -> int:
    return serve(args.cell, listen=args.listen, log_dir=args.log_dir, time_factor=args.time_factor,
                 data_dirs=tuple(args.data_dir), view_port=args.view_port)


def register_serve(subparsers) -> None:
    """Add `serve CELL` to the `cell` command's subparsers."""
    p = subparsers.add_parser("serve", help="serve remote control of a cell over zenoh until Ctrl-C")
    p.add_argument("cell", help="path to the cell YAML")
    p.add_argument("--listen", help="endpoint to listen on (default: driver.zenoh.service_endpoint)")
    p.add_argument("--log-dir", help="folder for the run logs (default: runs/ beside the cell file)")
    p.add_argument("--time-factor", type=float, help="mock bridge's time factor (scales step timeouts)")
    p.add_argument("--data-dir", action="append", default=[], help="a folder whose files requests may name "
                   "(repeatable; the cell file's folder and the log folder always are)")
    p.add_argument("--view-port", type=int, default=None,
                   help="also serve the 3-D viewer with the live robot state on 127.0.0.1 at this port")
    p.set_defaults(func=cmd_serve)
