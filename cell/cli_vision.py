"""`cell perceive`, `cell teach` and `cell calibrate intrinsics|extrinsics`: the vision subcommands of the CLI.

`register(subparsers)` adds them to the `cell` parser. Human summary by default, `--json` for machines; a part
not found makes `perceive` exit 1 (the other parts are still reported).
"""

from __future__ import annotations

import argparse
import warnings
from typing import TYPE_CHECKING

from cell.cli_output import print_json
from cell.errors import CellError

if TYPE_CHECKING:
    import numpy as np

# numpy/scipy are imported inside the commands: `cell --help` imports this module


def _out(args, obj: dict, text: str) -> None:
    print_json(obj) if args.json else print(text)


def _rpy_deg(X: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():  # a part on its side is at pitch -90 deg: gimbal lock is expected, not news
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(X[:3, :3]).as_euler("xyz", degrees=True)


def _pose_dict(X: np.ndarray) -> dict:
    return {"xyz_m": X[:3, 3].tolist(), "rpy_deg": _rpy_deg(X).tolist(), "matrix": X.tolist()}


def _pose_text(X: np.ndarray) -> str:
    rpy = _rpy_deg(X)
    return (f"xyz ({X[0, 3]:.4f}, {X[1, 3]:.4f}, {X[2, 3]:.4f}) m  "
            f"rpy ({rpy[0]:.2f}, {rpy[1]:.2f}, {rpy[2]:.2f}) deg")


def _board_pose(text: str | None) -> np.ndarray | None:
    """X_WM from "x,y,z,roll,pitch,yaw" (m, deg)."""
    import numpy as np

    if text is None:
        return None
    try:
        v = [float(s) for s in text.split(",")]
        if len(v) != 6 or not np.all(np.isfinite(v)):
            raise ValueError
    except ValueError:
        raise CellError(f"--board-pose {text!r}: give x,y,z,roll,pitch,yaw of the board frame in W (m, deg)") from None
    from cell.config import PoseSpec

    return PoseSpec(xyz_m=tuple(v[:3]), rpy_deg=tuple(v[3:])).matrix()


def cmd_perceive(args) -> int:
    import numpy as np

    from cell.build import Cell
    from cell.vision import open_source, perceive

    cell = Cell.load(args.cell)
    pc = cell.config.perception
    max_frames = args.max_frames or (pc.max_frames if pc is not None else 20)
    parts = perceive(cell, open_source(cell, args.source, topic=args.topic, max_frames=max_frames), max_frames,
                     use_recorded_camera=args.use_recorded_camera)
    obj = {"cell": str(cell.path), "source": args.source, "parts": {
        n: {"found": p.found, "reason": p.reason, "frames_found": p.n_found, "frames": p.n_frames,
            **({"X_WP": _pose_dict(p.X_WP), "placement": p.placement, "marker_ids": p.marker_ids,
                "spread_mm": _measured(1000 * p.spread_t_m),
                "spread_deg": _measured(float(np.degrees(p.spread_r_rad)))} if p.found else {})}
        for n, p in parts.items()}}
    lines = []
    for n, p in parts.items():
        if p.found:
            spread = (f"spread {1000 * p.spread_t_m:.2f} mm / {np.degrees(p.spread_r_rad):.2f} deg"
                      if np.isfinite(p.spread_t_m) else f"spread not measured ({p.n_found} frame)")
            lines.append(f"{n}: {_pose_text(p.X_WP)}  placement {p.placement}, markers {p.marker_ids}, "
                         f"{p.n_found}/{p.n_frames} frames, {spread}")
        else:
            lines.append(f"{n}: NOT FOUND - {p.reason}")
    _out(args, obj, "\n".join(lines))
    return 0 if all(p.found for p in parts.values()) else 1


def _measured(value: float) -> float | None:
    """A spread for JSON: None when it was not measured (NaN)."""
    import numpy as np

    return float(value) if np.isfinite(value) else None


def cmd_teach(args) -> int:
    import numpy as np

    from cell.build import Cell
    from cell.vision import open_source, teach

    cell = Cell.load(args.cell)
    src = open_source(cell, args.source, topic=args.topic, scene="teach", max_frames=args.max_frames)
    if len(cell.part_names) > 2:
        return _teach_parts(args, cell, src)
    res = teach(cell, src, max_frames=args.max_frames or 60, refine_contact=not args.no_contact,
                source_name=str(args.source), use_recorded_camera=args.use_recorded_camera)
    a, b = res.parts
    obj = {"teach_file": str(res.path), "backup": str(res.backup) if res.backup else None, "parts": list(res.parts),
           "X_AB": _pose_dict(res.X_AB), **res.info}
    text = (f"taught X_{a}{b}: {_pose_text(res.X_AB)}\n"
            f"  {res.n_used} of {res.n_frames} frames, spread {1000 * res.spread_t_m:.2f} mm / "
            f"{np.degrees(res.spread_r_rad):.2f} deg, contact shift {1000 * res.contact_shift_m:+.2f} mm\n"
            f"  wrote {res.path}" + (f" (previous kept as {res.backup.name})" if res.backup else ""))
    _out(args, obj, text)
    return 0


def _teach_parts(args, cell, src) -> int:
    """`cell teach` for three or more parts: every part's pose relative to the first."""
    from cell.teach_parts import teach_parts

    res = teach_parts(cell, src, max_frames=args.max_frames or 60, refine_contact=not args.no_contact,
                      source_name=str(args.source), use_recorded_camera=args.use_recorded_camera)
    obj = {"teach_file": str(res.path), "backup": str(res.backup) if res.backup else None,
           "poses": {n: _pose_dict(X) for n, X in res.poses.items()}, **res.info}
    lines = [f"taught X_{cell.part_names[0]}{n}: {_pose_text(X)}" for n, X in res.poses.items()
             if n != cell.part_names[0]]
    lines.append(f"  {res.n_used} of {res.n_frames} frames show every part; contact shifts "
                 f"{res.info['contact_shift_mm']} mm")
    lines.append(f"  wrote {res.path}" + (f" (previous kept as {res.backup.name})" if res.backup else ""))
    _out(args, obj, "\n".join(lines))
    return 0


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        return w, h
    except ValueError:
        raise CellError(f"--size {text!r}: give WIDTHxHEIGHT in pixels, e.g. 1280x720") from None


def cmd_intrinsics(args) -> int:
    import numpy as np

    from calibration.camera import CameraModel
    from cell.build import Cell
    from cell.calibrate import board_spec, intrinsics
    from cell.vision import open_source

    cell = Cell.load(args.cell) if args.cell else None
    board = board_spec(args.board)
    text = str(args.source)
    camera = None
    if text.isdigit() or "://" in text:  # a live camera needs its resolution to open
        camera = CameraModel.ideal(*_size(args.size), frame_id=args.frame_id)
    elif text.lower().endswith(".mcap"):
        camera = CameraModel.ideal(1, 1)  # pixels only: intrinsics never reads the source's camera model
    src = open_source(cell, args.source, topic=args.topic, camera=camera, max_frames=args.max_frames, scene="table")
    res, path = intrinsics(src, board, args.out, frame_id=args.frame_id, max_frames=args.max_frames or 400)
    K, std = res.camera.K, res.std_K
    distance, where = _working_distance(cell, args.working_distance)
    centre, worst = res.position_error_m(distance)
    obj = {"camera_file": str(path), "rms_px": res.rms_px, "views_used": len(res.used),
           "views_rejected": len(res.rejected),
           "K": K.tolist(), "dist": res.camera.dist.tolist(), "width": res.camera.width, "height": res.camera.height,
           "std_fx_fy_cx_cy_px": std.tolist(), "working_distance_m": distance,
           "position_error_mm": {"centre": 1000 * centre, "worst": 1000 * worst},
           "rejected": {str(v.stamp): v.reasons for v in res.rejected}}
    text = (f"intrinsics from {len(res.used)} views ({len(res.rejected)} rejected): RMS {res.rms_px:.3f} px\n"
            f"  fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px (1-sigma {std[0]:.2f} "
            f"{std[1]:.2f} {std[2]:.2f} {std[3]:.2f}), dist {np.round(res.camera.dist, 5).tolist()}\n"
            f"  expected position error from these sigmas at {distance:.2f} m ({where}): {1000 * centre:.2f} mm at the "
            f"image centre, up to {1000 * worst:.2f} mm at the edges; recalibrate if that exceeds what the task "
            f"allows\n  wrote {path}")
    _out(args, obj, text)
    return 0


def _working_distance(cell, given: float | None) -> tuple[float, str]:
    """(metres, where from): --working-distance, else the cell's working distance (camera to the assembly position;
    extrinsics file, else the inline perception.X_WC), else 1 m."""
    import numpy as np

    if given is not None:
        if not (np.isfinite(given) and given > 0):
            raise CellError(f"--working-distance {given}: give a distance in metres > 0")
        return float(given), "--working-distance"
    if cell is not None and cell.config.perception is not None:
        from calibration.errors import CalibrationError
        from calibration.files import load_extrinsics
        from cell.vision import working_distance_m

        pc = cell.config.perception
        X_WC = pc.X_WC.matrix() if pc.X_WC is not None else None
        if pc.extrinsics_file is not None and pc.extrinsics_file.is_file():
            try:
                X_WC = load_extrinsics(pc.extrinsics_file).X_WC
            except CalibrationError:  # reported by the commands that use the extrinsics; the inline pose will do
                pass
        if X_WC is not None:
            return working_distance_m(cell, X_WC), "camera to the assembly position"
    return 1.0, "no --cell or --working-distance given: per metre"


LIVE_STALE_FRAMES = 3     # frames dropped before each live capture: the camera buffer holds ones from the move


def _live_capture(cell, spec, stack):
    """capture() from a live camera: the newest frame after the robot settled."""
    from cell.vision import open_source

    frames = stack.enter_context(open_source(cell, spec, max_frames=100_000)).frames()

    def capture():
        for _ in range(LIVE_STALE_FRAMES):
            next(frames, None)
        frame = next(frames, None)
        if frame is None:
            raise CellError(f"camera {spec}: no more frames")
        return frame.image

    return capture


def _handeye_source(cell, args, hb) -> str:
    """The hand-eye image source: `synthetic` or a live camera (index/URL); recordings cannot follow the robot."""
    source, pc = args.source, cell.config.perception
    if source is None and pc.source is not None:   # the cell file's default source
        source = {"synthetic": "synthetic", "camera": pc.source.device}.get(pc.source.type, pc.source.path)
    text = "" if source is None else str(source)
    if text != "synthetic" and not (text.isdigit() or "://" in text):
        raise CellError(f"--method handeye --source {source or '(none given)'}: needs an image taken at each robot "
                        "pose; give `synthetic` (rendered at the robot's reported pose) or a live camera "
                        "(index or URL)")
    if text == "synthetic" and hb.mount is None:
        raise CellError(f"{cell.path}: `--source synthetic` renders the board at perception.hand_board.mount; give it")
    return text


def _handeye(cell, args):
    """Hand-eye through the robot bridge (--robot zenoh, the default), the images from `_handeye_source`."""
    import contextlib

    from cell.calibrate import HANDEYE_NEEDS_ROBOT, hand_board
    from cell.handeye_robot import handeye_on_robot, synthetic_board_capture
    from cell.robot_link import connect_driver

    spec, hb, _ = hand_board(cell, args.board)
    try:  # first: without a robot nothing else matters
        driver = connect_driver(cell, timeout_s=args.connect_timeout)
    except CellError as exc:
        raise CellError(f"--method handeye: {HANDEYE_NEEDS_ROBOT} ({cell.path}): {exc}") from exc
    with contextlib.ExitStack() as stack:
        stack.enter_context(driver)     # disconnects on every exit path, also when the source is refused
        source = _handeye_source(cell, args, hb)
        capture = (synthetic_board_capture(cell, driver, hb.arm, spec, hb.mount.matrix()) if source == "synthetic"
                   else _live_capture(cell, source, stack))
        return handeye_on_robot(cell, driver, capture, method=args.handeye_method, board=args.board)


def cmd_extrinsics(args) -> int:
    from cell.build import Cell
    from cell.calibrate import extrinsics_table, table_board, write_extrinsics
    from cell.vision import open_source

    cell = Cell.load(args.cell)
    if args.method == "table":
        board, X_WM = table_board(cell, args.board, _board_pose(args.board_pose))
        src = open_source(cell, args.source, topic=args.topic, max_frames=args.max_frames)
        res, camera = extrinsics_table(cell, src, board, X_WM, max_frames=args.max_frames or 20)
    else:
        res, camera = _handeye(cell, args)
    path, backup = write_extrinsics(cell, res, camera)
    s = res.summary()
    obj = {"extrinsics_file": str(path), "backup": str(backup) if backup else None, "method": res.method,
           "X_WC": _pose_dict(res.X_WC), "residuals": s, "skipped": [list(map(str, k)) for k in res.skipped],
           "per_view": [{"view": str(r.stamp), "corners": r.n_corners, "translation_mm": r.translation_mm,
                         "rotation_deg": r.rotation_deg, "reprojection_px": r.reproj_rms_px} for r in res.residuals]}
    if res.X_GM is not None:
        obj["X_GM"] = _pose_dict(res.X_GM)
    lines = [f"X_WC ({res.method}): {_pose_text(res.X_WC)}",
             f"  RMS {res.rms_px:.3f} px over {len(res.residuals)} views"]
    if res.X_GM is not None:
        lines.append(f"  board on the hand X_GM: {_pose_text(res.X_GM)}")
        lines += [f"  pose {r.stamp}: {r.n_corners} corners, {r.translation_mm:.2f} mm / {r.rotation_deg:.3f} deg, "
                  f"{r.reproj_rms_px:.3f} px" for r in res.residuals]
        lines += [f"  pose {i}: skipped - {why}" for i, why in res.skipped]
    lines.append(f"  wrote {path}" + (f" (previous kept as {backup.name})" if backup else ""))
    _out(args, obj, "\n".join(lines))
    return 0


def register(subparsers) -> None:
    """Add perceive, teach and calibrate to the `cell` CLI's subparsers."""
    src_help = "an MCAP file, a folder of images, a camera index or URL, or `synthetic` (default: perception.source)"

    def common(p: argparse.ArgumentParser, frames_default: int | None, source_help: str = src_help) -> None:
        p.add_argument("--source", help=source_help)
        p.add_argument("--topic", help="image topic of an MCAP source (default: perception.image_topic)")
        p.add_argument("--max-frames", type=int, default=frames_default, help="frames to use at most")
        p.add_argument("--json", action="store_true")

    recorded_help = ("read the recording with its own CameraInfo instead of perception.camera_file (by default they "
                     "are compared: another resolution is refused, other intrinsics warned about)")
    p = subparsers.add_parser("perceive", help="part poses on the table from the camera")
    p.add_argument("cell", help="path to the cell YAML")
    common(p, None)
    p.add_argument("--use-recorded-camera", action="store_true", help=recorded_help)
    p.set_defaults(func=cmd_perceive)

    p = subparsers.add_parser("teach", help="teach the assembled relative pose X_AB and write the teach file")
    p.add_argument("cell", help="path to the cell YAML")
    common(p, None)
    p.add_argument("--use-recorded-camera", action="store_true", help=recorded_help)
    p.add_argument("--no-contact", action="store_true", help="keep X_AB as seen (no shift to mesh contact)")
    p.set_defaults(func=cmd_teach)

    cal = subparsers.add_parser("calibrate", help="camera calibration: intrinsics or extrinsics")
    calsub = cal.add_subparsers(dest="calibration", required=True)
    p = calsub.add_parser("intrinsics", help="K and distortion from ChArUco views -> ROS camera_info YAML")
    common(p, None, "an MCAP file, a folder of images, a camera index or URL, or `synthetic` (with --cell)")
    p.add_argument("--board", required=True, help="charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT[:legacy]")
    p.add_argument("--out", default="camera.yaml", help="camera file to write (default camera.yaml)")
    p.add_argument("--frame-id", default="camera", help="camera frame id written to the file")
    p.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT of a live camera")
    p.add_argument("--cell",
                   help="a cell file (for `--source synthetic`, and the working distance of the error report)")
    p.add_argument("--working-distance", type=float,
                   help="distance (m) for the expected position error (default: the cell camera to the assembly "
                        "position, with --cell; else 1 m)")
    p.set_defaults(func=cmd_intrinsics)

    p = calsub.add_parser("extrinsics", help="camera pose X_WC -> the cell's extrinsics file")
    p.add_argument("cell", help="path to the cell YAML")
    p.add_argument("--method", choices=["table", "handeye"], required=True)
    common(p, None)
    p.add_argument("--board", help="board spec (default: perception.table_board / hand_board)")
    p.add_argument("--board-pose", help="table board X_WM as x,y,z,roll,pitch,yaw (m, deg; default: the cell file)")
    p.add_argument("--robot", choices=["zenoh"], default="zenoh",
                   help="hand-eye: the robot connection (default zenoh: the bridge of `cell bridge CELL`)")
    p.add_argument("--connect-timeout", type=float, default=5.0, help="hand-eye: seconds to wait for the bridge")
    p.add_argument("--handeye-method", default="park", help="hand-eye seed method (tsai, park, horaud, ..., shah, li)")
    p.set_defaults(func=cmd_extrinsics)
