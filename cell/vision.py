"""Cell-side vision: the cell file's camera, markers and table mapped onto perception; sources, perceive, teach.

Frames: W robot base, C camera, T table top (z up, z_W = z_T), P a part, A/B the two parts. Lengths in metres.
The camera model comes from `perception.camera_file`, X_WC from `perception.extrinsics_file` (the inline
`perception.X_WC` only when that file is absent); the marker layouts from `parts.<name>.markers`.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from calibration.camera import CameraModel, load_camera_yaml
from calibration.errors import CalibrationError
from calibration.files import load_extrinsics
from cell.build import Cell
from cell.config import PerceptionConfig
from cell.errors import CellError
from cell.image_folder import ImageFolderSource
from perception.errors import PerceptionError
from perception.markers import DetectorConfig, MarkerDetector
from perception.parts import MarkerSpec, PartMarkers, PartPoseEstimator, fuse_poses, snap_to_table
from perception.sources import FrameSource, McapSource, OpenCVCamera, SyntheticSource
from perception.synthetic import Scene, SyntheticCamera, Table, body_with_markers
from perception.teach import refine_to_contact, teach_relative_pose
from planner.collision import overlap_test
from planner.errors import PlannerError

log = logging.getLogger(__name__)

CAMERA_TOLERANCE_PX = 2.0   # largest pixel shift between the recording's camera and the camera file before a warning


def perception_config(cell: Cell) -> PerceptionConfig:
    """The cell file's perception section, or a CellError saying it is needed."""
    if cell.config.perception is None:
        raise CellError(f"{cell.path} has no perception section; add perception.camera_file (and markers on "
                        f"the parts) to use the camera")
    return cell.config.perception


def marker_layouts(cell: Cell) -> list[PartMarkers]:
    """Each part's marker layout (ids, sizes, X_PM) from parts.<name>.markers."""
    bare = [n for n, p in cell.config.parts.items() if not p.markers]
    if bare:
        raise CellError(f"{cell.path}: parts {bare} have no markers; give parts.<name>.markers as "
                        f"[{{id, size_m, xyz_m, rpy_deg}}, ...]")
    return [PartMarkers(n, tuple(MarkerSpec(m.id, m.size_m, m.matrix()) for m in p.markers))
            for n, p in cell.config.parts.items()]


def table_frame(cell: Cell) -> np.ndarray:
    """X_WT: the table-top frame (z up, on the table surface)."""
    X = np.eye(4)
    X[2, 3] = cell.config.table.height_m
    return X


def cell_camera(cell: Cell) -> CameraModel:
    """The calibrated camera model from perception.camera_file (ROS camera_info YAML)."""
    path = Path(perception_config(cell).camera_file)
    if not path.is_file():  # checked here, not at load: a new cell is loadable before its first calibration
        raise CellError(f"perception.camera_file {path} does not exist yet: run `cell calibrate intrinsics "
                        f"--source SRC --board SPEC --out {path}` first")
    try:
        return load_camera_yaml(path)
    except CalibrationError as exc:
        raise CellError(f"perception.camera_file: {exc}") from exc


@dataclass
class Vision:
    """A cell's perception inputs: calibrated camera, X_WC (and where it came from), layouts, placements."""

    cell: Cell
    camera: CameraModel
    X_WC: np.ndarray
    X_WC_from: str
    layouts: list[PartMarkers]
    detector_config: DetectorConfig

    @classmethod
    def of(cls, cell: Cell) -> "Vision":
        """Load the camera file and the extrinsics (or the inline fallback) named by the cell file."""
        pc = perception_config(cell)
        camera = cell_camera(cell)
        if pc.extrinsics_file is not None and Path(pc.extrinsics_file).is_file():
            try:
                ext = load_extrinsics(pc.extrinsics_file)
            except CalibrationError as exc:
                raise CellError(f"perception.extrinsics_file: {exc}") from exc
            X_WC, where = ext.X_WC, f"{pc.extrinsics_file} ({ext.method}, {ext.stamp})"
        elif pc.X_WC is not None:
            X_WC, where = pc.X_WC.matrix(), "perception.X_WC in the cell file"
            log.warning("extrinsics file %s absent: using the cell file's inline perception.X_WC", pc.extrinsics_file)
        else:
            raise CellError(f"{cell.path}: no camera pose: extrinsics file {pc.extrinsics_file} is absent and there "
                            f"is no perception.X_WC; run `cell calibrate extrinsics {cell.path} --method table ...`")
        detector = DetectorConfig(pc.dictionary, pc.corner_refinement, image_gamma=pc.image_gamma,
                                  quiet_zone_frac=pc.quiet_zone_frac)
        return cls(cell, camera, X_WC, where, marker_layouts(cell), detector)

    @cached_property
    def placements(self) -> dict[str, np.ndarray]:
        """Stable placements X_TP (K, 4, 4) of each part, from planner.placements at the cell's stability ratio."""
        from planner.placements import stable_placements

        ratio = self.cell.config.planning.stability_ratio
        try:
            return {n: np.array([pl.X_TP for pl in stable_placements(p, ratio=ratio)])
                    for n, p in self.cell.parts.items()}
        except PlannerError as exc:
            raise CellError(f"stable placements: {exc}") from exc

    def estimator(self) -> PartPoseEstimator:
        return PartPoseEstimator(self.layouts, self.camera)

    def detector(self) -> MarkerDetector:
        return MarkerDetector(self.detector_config)


def working_distance_m(cell: Cell, X_WC: np.ndarray) -> float:
    """Distance (m) from the camera at X_WC to the assembly position on the table: the cell's working distance."""
    target = np.array([*cell.config.assembly.position_xy_m, cell.config.table.height_m])
    return float(np.linalg.norm(target - np.asarray(X_WC)[:3, 3]))


def marker_size_report(cell: Cell) -> dict:
    """Each part's markers' frontal side (px) at the working distance and a warning per part whose markers are
    smaller than MIN_MARKER_SIDE_PX. Uses the camera file, else perception.synthetic; {} without perception."""
    from perception.markers import MIN_MARKER_SIDE_PX, marker_side_px

    pc = cell.config.perception
    if pc is None:
        return {}
    try:
        vision = Vision.of(cell)
        camera, X_WC, source = vision.camera, vision.X_WC, f"{pc.camera_file}"
    except CellError:
        if pc.synthetic is None:
            return {"warnings": [f"no camera file {pc.camera_file} yet: marker sizes not checked"]}
        camera, X_WC = synthetic_truth(cell)
        source = "perception.synthetic"
    d = working_distance_m(cell, X_WC)
    f = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    sides = {n: {m.id: round(marker_side_px(m.size_m, f, d), 1) for m in p.markers}
             for n, p in cell.config.parts.items() if p.markers}
    warnings = []
    for n, by_id in sides.items():
        small = {i: s for i, s in by_id.items() if s < MIN_MARKER_SIDE_PX}
        if small:
            warnings.append(f"part {n!r}: markers {sorted(small)} image at {min(small.values()):.0f}-"
                            f"{max(small.values()):.0f} px at the working distance {d:.2f} m (f {f:.0f} px, "
                            f"{source}); below {MIN_MARKER_SIDE_PX:.0f} px they are often lost under blur or glare: "
                            f"use markers of >= {1000 * MIN_MARKER_SIDE_PX * d / f:.0f} mm")
    return {"working_distance_m": round(d, 3), "f_px": round(f, 1), "min_side_px": MIN_MARKER_SIDE_PX,
            "marker_side_px": sides, "warnings": warnings}


# -- synthetic scenes of the cell (the demo's mock camera) ----------------------------------------------------


def synthetic_truth(cell: Cell) -> tuple[CameraModel, np.ndarray]:
    """The cell's simulated camera (perception.synthetic): its true model and true X_WC."""
    sc = perception_config(cell).synthetic
    if sc is None:
        raise CellError(f"{cell.path}: `synthetic` needs perception.synthetic (the simulated camera's width, height, "
                        f"K, dist, X_WC)")
    try:
        cam = CameraModel(K=np.array(sc.K, float), dist=np.array(sc.dist, float), width=sc.width, height=sc.height,
                          frame_id=sc.frame_id)
    except CalibrationError as exc:
        raise CellError(f"perception.synthetic: {exc}") from exc
    return cam, sc.X_WC.matrix()


def synthetic_camera(cell: Cell, seed: int = 0) -> SyntheticCamera:
    """The cell's mock camera rendering at its true pose, with the blur and noise of perception.synthetic."""
    sc = perception_config(cell).synthetic
    cam, X_WC = synthetic_truth(cell)
    return SyntheticCamera(cam, X_WC, blur_px=sc.blur_px, noise_dn=sc.noise_dn, seed=seed, supersample=2)


def synthetic_scene(cell: Cell, poses_X_WP: dict[str, np.ndarray]) -> Scene:
    """The table and the given parts (X_WP each) carrying their markers, for the synthetic camera."""
    pc = perception_config(cell)
    from perception.markers import DICTIONARIES

    layouts = {lay.part: lay for lay in marker_layouts(cell)}
    items = [body_with_markers(n, cell.parts[n].mesh, X, layouts[n], DICTIONARIES[pc.dictionary], pc.quiet_zone_frac)
             for n, X in poses_X_WP.items()]
    return Scene(items=items, table=Table(z_m=cell.config.table.height_m))


def synthetic_teach_pose(i: int, n: int) -> np.ndarray:
    """X_WA of the assembled pair in teach frame i of n: held 0.15 m above the table, pitched towards the camera."""
    from perception.parts import pose_from_xyz_rpy

    s = i / max(n - 1, 1)
    xyz = [0.30 + 0.05 * np.sin(2 * np.pi * s), -0.10 + 0.20 * s, 0.0 + 0.03 * np.cos(2 * np.pi * s)]
    rpy = [0.15 * np.sin(2 * np.pi * s + 0.5), 0.35 + 0.15 * np.cos(2 * np.pi * s), -0.6 + 1.2 * s]
    return pose_from_xyz_rpy(xyz, rpy)


SOURCE_FORMS = ("an MCAP file (*.mcap), a folder of images, a camera index (0) or URL (rtsp://...), `synthetic`, "
                "or `sim` (the parts where the bridge's sim-only key has them)")


def open_source(cell: Cell | None, spec, *, topic: str | None = None, scene: str = "table",
                max_frames: int | None = None, camera: CameraModel | None = None) -> FrameSource:
    """A FrameSource from a spec: MCAP path, image folder, camera index/URL, `synthetic` (needs the cell) or a
    CameraSourceConfig. Images are interpreted with `camera`, else the cell's camera file.

    `scene` picks the synthetic scene: "table" (parts at their initial poses) or "teach" (assembled, in the air).
    """
    from cell.config import CameraSourceConfig

    pc = cell.config.perception if cell is not None else None
    if spec is None:
        if pc is None or pc.source is None:
            raise CellError(f"no --source given and no perception.source in the cell file; give {SOURCE_FORMS}")
        spec = pc.source
    if isinstance(spec, CameraSourceConfig):
        topic = topic or spec.topic
        spec = {"mcap": spec.path, "folder": spec.path, "camera": spec.device, "synthetic": "synthetic",
                "sim": "sim"}[spec.type]
        if spec is None:
            raise CellError(f"perception.source: type needs a path or device; give {SOURCE_FORMS}")
    text = str(spec).strip()
    if text == "synthetic":
        if cell is None:
            raise CellError("`synthetic` needs a cell file (its perception.synthetic camera and parts)")
        return _synthetic_source(cell, scene, max_frames)
    if text == "sim":
        if cell is None:
            raise CellError("`sim` needs a cell file (its bridge endpoint, perception.synthetic camera and parts)")
        from cell.sim_cell import SimCameraSource

        return SimCameraSource(cell, max_frames or 4)
    if camera is None and cell is not None and pc is not None:  # after `synthetic`: it needs no camera file
        camera = cell_camera(cell)
    if isinstance(spec, int) or text.isdigit() or "://" in text:
        if camera is None:
            raise CellError(f"camera {text}: no camera model; give the cell file (perception.camera_file)")
        return OpenCVCamera(int(text) if text.isdigit() else text, camera, max_frames=max_frames or 20)
    path = Path(text)
    if path.is_dir():
        return ImageFolderSource(path, camera)
    if path.suffix.lower() == ".mcap":
        if not path.is_file():
            raise CellError(f"recording {path} does not exist")
        img_topic = topic or (pc.image_topic if pc else "/camera/image_raw/compressed")
        info_topic = pc.info_topic if pc else "/camera/camera_info"
        return McapSource(path, img_topic, info_topic=info_topic, camera=camera, truth_topic="/ground_truth/tf")
    raise CellError(f"source {text!r} is not {SOURCE_FORMS}")


def _synthetic_source(cell: Cell, scene: str, max_frames: int | None) -> SyntheticSource:
    """Synthetic frames of the cell: parts at their initial poses, or the assembled pair swept in the air."""
    sim = synthetic_camera(cell)
    if scene == "teach":
        n = max_frames or 12
        X_1P = cell.assembled_poses()    # two parts: the first at the identity, the second at X_AB
        return SyntheticSource(sim, lambda i: synthetic_scene(cell, {p: synthetic_teach_pose(i, n) @ X
                                                                     for p, X in X_1P.items()}), n)
    table = synthetic_scene(cell, cell.initial_poses())
    return SyntheticSource(sim, lambda i: table, max_frames or 4)


# -- perceive ---------------------------------------------------------------------------------------------------


@dataclass
class PerceivedPart:
    """A part's pose X_WP on the table (snapped to stable placement `placement`), or why it was not found."""

    part: str
    found: bool
    reason: str = ""
    X_WP: np.ndarray | None = None
    placement: int = -1
    n_found: int = 0              # frames in which the part was found (and agreed with the fused pose)
    n_frames: int = 0             # frames looked at
    spread_t_m: float = float("nan")
    spread_r_rad: float = float("nan")
    marker_ids: list[int] = field(default_factory=list)


def resolve_camera(vision: Vision, source: FrameSource, use_recorded_camera: bool = False) -> Vision:
    """The Vision to read `source` with: the camera file checked against the source's recorded CameraInfo.

    Different resolutions are refused, intrinsics that move a pixel more than CAMERA_TOLERANCE_PX are warned
    about; `use_recorded_camera` takes the recording's model instead of the camera file.
    """
    rec = getattr(source, "recorded_camera", None)
    path = perception_config(vision.cell).camera_file
    if rec is None:
        if use_recorded_camera:
            raise CellError("--use-recorded-camera: the source carries no CameraInfo; drop the flag to use the "
                            f"camera file {path}")
        return vision
    if use_recorded_camera:
        log.warning("using the recording's camera model (fx %.2f fy %.2f cx %.2f cy %.2f px), not %s",
                    rec.K[0, 0], rec.K[1, 1], rec.K[0, 2], rec.K[1, 2], path)
        return dataclasses.replace(vision, camera=rec)
    cam = vision.camera
    if (rec.width, rec.height) != (cam.width, cam.height):
        raise CellError(f"the recording's CameraInfo is {rec.width}x{rec.height} px but the camera file {path} is "
                        f"{cam.width}x{cam.height} px: another camera or mode; use its camera file, or "
                        f"--use-recorded-camera to trust the recording's model")
    shift = cam.pixel_difference(rec)
    if shift > CAMERA_TOLERANCE_PX:
        log.warning("the recording's CameraInfo (fx %.2f fy %.2f cx %.2f cy %.2f px) differs from the camera file %s "
                    "(fx %.2f fy %.2f cx %.2f cy %.2f px) by up to %.1f px across the image (tolerance %.1f px); "
                    "using the camera file, pass --use-recorded-camera to use the recording's",
                    rec.K[0, 0], rec.K[1, 1], rec.K[0, 2], rec.K[1, 2], path, cam.K[0, 0], cam.K[1, 1], cam.K[0, 2],
                    cam.K[1, 2], shift, CAMERA_TOLERANCE_PX)
    return vision


def _frames(vision: Vision, source: FrameSource, max_frames: int, use_recorded_camera: bool = False):
    """(vision, frame) for up to max_frames frames of `source`; the camera is resolved at the first frame
    (`resolve_camera`) and every frame is checked against its image size."""
    n = 0
    with source:
        for frame in source.frames():
            if n == 0:
                vision = resolve_camera(vision, source, use_recorded_camera)
            h, w = frame.image.shape[:2]
            try:
                vision.camera.check_image_size(w, h, what=f"frame {n} of the source")
            except CalibrationError as exc:
                raise CellError(str(exc)) from exc
            yield vision, frame
            n += 1
            if n >= max_frames:
                return
    if n == 0:
        raise CellError("the source gave no frames; check the recording, folder or camera")


def perceive(cell: Cell, source: FrameSource, max_frames: int = 20, use_recorded_camera: bool = False,
             on_frame=None) -> dict[str, PerceivedPart]:
    """Poses X_WP of the parts lying on the table, fused over up to max_frames frames; per-part reason if not found.

    A part is found when at least perception.min_frames of the frames read (all of them, if fewer were read)
    agree on its pose; the spread is reported only when two or more frames were fused.
    `on_frame(vision, frame, detections, poses)`, if given, sees each frame with its markers and the parts' X_CP.
    """
    vision = Vision.of(cell)
    detector = vision.detector()
    estimator = None
    X_WT = table_frame(cell)
    hits: dict[str, list] = {n: [] for n in cell.part_names}
    misses: dict[str, list[tuple[int, str]]] = {n: [] for n in cell.part_names}
    unknown: set[int] = set()
    n_frames = 0
    for vis, frame in _frames(vision, source, max_frames, use_recorded_camera):
        if estimator is None:
            vision, estimator = vis, vis.estimator()
        detections = detector.detect(frame.image, estimator.wanted_ids())
        unknown.update(estimator.unknown_ids(detections))
        estimates = estimator.estimate(detections)
        if on_frame is not None:
            on_frame(vision, frame, detections, estimates)
        for part, pose in estimates.items():
            tp = snap_to_table(pose, vision.camera, vision.X_WC, X_WT, vision.placements[part])
            if tp.found:
                hits[part].append((n_frames, tp, pose.marker_ids))
            else:
                misses[part].append((n_frames, tp.reason))
        n_frames += 1
    if unknown:
        log.warning("marker ids %s belong to no part of %s", sorted(unknown), cell.path)
    need = min(perception_config(cell).min_frames, n_frames)
    out = {}
    for part in cell.part_names:
        if not hits[part]:
            reason, count = Counter(r for _, r in misses[part]).most_common(1)[0]
            out[part] = PerceivedPart(part, False, f"{part} not found in {n_frames} frames: {reason}"
                                      + (f" (frames {_frame_list([i for i, r in misses[part] if r == reason])})"
                                         if count < n_frames else ""), n_frames=n_frames)
            continue
        # the placement most frames agree on, then a robust mean of those snapped poses (it stays on the table:
        # the mean of R_z(yaw_i) R_k is R_z(mean yaw) R_k)
        placement = Counter(tp.placement for _, tp, _ in hits[part]).most_common(1)[0][0]
        same = [(i, tp, ids) for i, tp, ids in hits[part] if tp.placement == placement]
        fused = fuse_poses(np.array([tp.X_WP for _, tp, _ in same]))
        if fused.n_used < need:
            seen = [i for i, _, _ in hits[part]]
            why = Counter(r for _, r in misses[part]).most_common(1)[0][0] if misses[part] else ""
            out[part] = PerceivedPart(part, False, f"{part} found in only {fused.n_used} agreeing of {n_frames} "
                                      f"frames (frames {_frame_list(seen)}), need {need} (perception.min_frames)"
                                      + (f"; elsewhere: {why}" if why else ""), n_found=fused.n_used,
                                      n_frames=n_frames)
            continue
        ids = sorted({i for _, _, m in same for i in m})
        measured = fused.n_used >= 2
        out[part] = PerceivedPart(part, True, "", fused.X, placement, fused.n_used, n_frames,
                                  fused.spread_t_m if measured else float("nan"),
                                  fused.spread_r_rad if measured else float("nan"), ids)
    return out


def _frame_list(frames: list[int], limit: int = 8) -> str:
    """Frame numbers as text, the first `limit` of them."""
    text = ", ".join(str(i) for i in frames[:limit])
    return text + (f", ... ({len(frames)} in all)" if len(frames) > limit else "")


# -- teach ------------------------------------------------------------------------------------------------------


@dataclass
class TeachResult:
    """The taught X_AB written to `path` (previous file kept at `backup`), with its quality numbers."""

    path: Path
    backup: Path | None
    X_AB: np.ndarray
    parts: tuple[str, str]
    n_used: int
    n_frames: int
    spread_t_m: float
    spread_r_rad: float
    contact_shift_m: float
    info: dict


def teach_path(cell: Cell) -> Path:
    """Where the teach file goes: assembly.teach_file, else teach.yaml beside the cell file."""
    return Path(cell.config.assembly.teach_file or cell.path.parent / "teach.yaml")


def teach(cell: Cell, source: FrameSource, max_frames: int = 60, refine_contact: bool = True,
          source_name: str = "", use_recorded_camera: bool = False) -> TeachResult:
    """Teach X_AB from frames showing both parts assembled and write the teach file (atomic, backup kept)."""
    from cell.teachfile import write_teach_file

    if len(cell.part_names) != 2:
        raise CellError(f"teach() teaches the two parts' X_AB; this cell has {len(cell.part_names)} parts: use "
                        f"cell.teach_parts.teach_parts (every part's pose relative to the first)")
    vision = Vision.of(cell)
    detector, estimator = vision.detector(), None
    a, b = cell.part_names
    per_frame = []
    for vis, f in _frames(vision, source, max_frames, use_recorded_camera):
        if estimator is None:
            vision, estimator = vis, vis.estimator()
        per_frame.append(estimator.estimate(detector.detect(f.image, estimator.wanted_ids())))
    try:
        res = teach_relative_pose(per_frame, a, b)
    except PerceptionError as exc:
        raise CellError(str(exc)) from exc
    X_AB, shift = res.X_AB, 0.0
    if refine_contact:
        try:
            X_AB, shift = refine_to_contact(cell.parts[a].mesh, cell.parts[b].mesh, res.X_AB, overlap_test)
        except (PerceptionError, PlannerError) as exc:
            raise CellError(f"taught X_AB: {exc}") from exc
    info = {"source": source_name or type(source).__name__, "frames_used": res.n_used, "frames_seen": res.n_frames,
            "spread_mm": round(1000 * res.spread_t_m, 4), "spread_deg": round(float(np.degrees(res.spread_r_rad)), 4),
            "contact_shift_mm": round(1000 * shift, 4), "camera": vision.camera.frame_id,
            "rejected_frames": res.rejected[:5]}
    path = teach_path(cell)
    backup = path.with_suffix(path.suffix + ".bak") if path.exists() else None
    write_teach_file(path, X_AB, (a, b), info)
    return TeachResult(path, backup, X_AB, (a, b), res.n_used, res.n_frames, res.spread_t_m, res.spread_r_rad,
                       shift, info)
