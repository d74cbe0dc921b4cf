"""Teach a cell of three or more parts: every part's assembled pose relative to the first, from one view.

The whole assembly is held in front of the camera; each frame's part poses give X_1P = inv(X_C1) @ X_CP per part,
fused over the frames (perception.teach), then nudged along the first part's z onto the parts below (contact).
The N-part teach file (cell.teachfile, version 2) is written atomically with a backup.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.errors import CellError
from perception.errors import PerceptionError
from perception.sources import FrameSource
from perception.teach import refine_assembly_to_contact, teach_assembled_poses
from planner.collision import overlap_test
from planner.errors import PlannerError


@dataclass
class PartsTeachResult:
    """The taught X_1P per part, written to `path` (the previous file kept at `backup`), with quality numbers."""

    path: Path
    backup: Path | None
    poses: dict[str, np.ndarray]
    n_used: int
    n_frames: int
    info: dict


def teach_parts(cell: Cell, source: FrameSource, max_frames: int = 60, refine_contact: bool = True,
                source_name: str = "", use_recorded_camera: bool = False) -> PartsTeachResult:
    """Teach every part's assembled pose from frames of the whole assembly and write the N-part teach file."""
    from cell.teachfile import write_teach_poses
    from cell.vision import Vision, _frames, teach_path

    vision = Vision.of(cell)
    detector, estimator = vision.detector(), None
    names = cell.part_names
    per_frame = []
    for vis, f in _frames(vision, source, max_frames, use_recorded_camera):
        if estimator is None:      # the camera is resolved against the source at its first frame
            vision, estimator = vis, vis.estimator()
        per_frame.append(estimator.estimate(detector.detect(f.image, estimator.wanted_ids())))
    try:
        res = teach_assembled_poses(per_frame, names)
        poses, shifts = res.poses, {}
        if refine_contact:
            poses, shifts = refine_assembly_to_contact({n: cell.parts[n].mesh for n in names}, res.poses,
                                                       overlap_test)
    except (PerceptionError, PlannerError) as exc:
        raise CellError(f"teach: {exc}") from exc
    info = {"source": source_name or type(source).__name__, "frames_seen": len(per_frame),
            "frames_used": {p: r.n_used for p, r in res.per_part.items()},
            "spread_mm": {p: round(1000 * r.spread_t_m, 4) for p, r in res.per_part.items()},
            "spread_deg": {p: round(float(np.degrees(r.spread_r_rad)), 4) for p, r in res.per_part.items()},
            "contact_shift_mm": {p: round(1000 * s, 4) for p, s in shifts.items()}, "camera": vision.camera.frame_id}
    path = teach_path(cell)
    backup = path.with_suffix(path.suffix + ".bak") if path.exists() else None
    write_teach_poses(path, poses, info)
    return PartsTeachResult(path, backup, poses, res.n_used, len(per_frame), info)
