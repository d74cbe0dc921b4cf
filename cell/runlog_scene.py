"""Feeds a run log's 3-D view from the workflow: the scene, camera frames with their overlays, where parts are."""

from __future__ import annotations

import logging

import numpy as np

from cell.build import Cell
from cell.errors import CellError
from cell.runlog import ANNOTATIONS_TOPIC, CALIBRATION_TOPIC, DETECTIONS_TOPIC, IMAGE_TOPIC, RunLog
from cell.scene3d import CellScene, Hold, part_outline_px, plan_holds

log = logging.getLogger(__name__)


def start_scene(runlog: RunLog, cell: Cell) -> CellScene:
    """Write the cell's URDF and geometry to the log (with the camera pose when the cell has one)."""
    scene = CellScene(cell)
    X_WC = camera_frame = None
    if cell.config.perception is not None:
        from cell.vision import Vision

        try:
            vision = Vision.of(cell)
            X_WC, camera_frame = vision.X_WC, vision.camera.frame_id
        except CellError as exc:   # a cell before its first calibration still logs the robot
            log.info("run log without the camera: %s", exc)
    runlog.scene(scene, cell.q_rest, X_WC=X_WC, camera_frame=camera_frame)
    return scene


def frame_logger(runlog: RunLog, scene: CellScene):
    """A `perceive(on_frame=...)` callback: image, calibration, marker and part-outline overlays, detections."""
    def on_frame(vision, frame, detections, estimates) -> None:
        cam = vision.camera
        runlog.image(IMAGE_TOPIC, frame.image, frame.stamp_ns, cam.frame_id)
        runlog.calibration(CALIBRATION_TOPIC, cam, frame.stamp_ns)   # one per image, at the image's stamp
        outlines = {n: part_outline_px(scene.part_meshes[n].vertices, p.X_CP, cam)
                    for n, p in estimates.items() if p.found and p.X_CP is not None}
        runlog.annotations(ANNOTATIONS_TOPIC, frame.stamp_ns, {d.marker_id: d.corners_px for d in detections},
                           {n: o for n, o in outlines.items() if len(o) >= 3}, scene.part_colours)
        runlog.json(DETECTIONS_TOPIC, {
            "stamp_ns": frame.stamp_ns, "frame_id": cam.frame_id,
            "markers": [{"id": d.marker_id, "corners_px": d.corners_px} for d in detections],
            "parts": {n: {"found": bool(p.found), "reason": p.reason, "marker_ids": list(p.marker_ids),
                          "X_CP": None if p.X_CP is None else np.asarray(p.X_CP)} for n, p in estimates.items()}},
            stamp_ns=frame.stamp_ns)

    return on_frame


class HoldFollower:
    """Attaches and releases parts in the run log as the executor reports the plan's gripper actions."""

    def __init__(self, runlog: RunLog, plan):
        self.runlog = runlog
        self.holds: list[Hold] = plan_holds(plan)
        self._next = 0
        self._holder: dict[str, object] = {}     # part -> the arm holding it

    def on_gripper(self, arm: str, command: str) -> None:
        """The executor is about to run gripper action `command` on `arm` (the robot is at rest)."""
        if self._next >= len(self.holds):
            return
        hold = self.holds[self._next]
        if hold.arm.value != arm or hold.command != command:
            log.warning("gripper %s %s does not match the plan's next action %s %s; parts not followed",
                        arm, command, hold.arm.value, hold.command)
            self._next = len(self.holds)
            return
        self._next += 1
        if command == "close":
            self.runlog.attach_part(hold.part, hold.arm, hold.X_GP)
            self._holder[hold.part] = hold.arm
        elif self._holder.get(hold.part) == hold.arm:    # a giver opening after a hand-over holds nothing
            self.runlog.release_part(hold.part)
            del self._holder[hold.part]
