"""JSON schemas (draft 2020-12) of the run log's own channels: the documents Foxglove has no message type for.

Each schema names the keys a reader may rely on and their types; documents may carry more keys (the plan's
full format is docs/plan-format.md). Tests validate every logged message against the schema stored in the file.
"""

from __future__ import annotations

_NUM = {"type": "number"}
_STR = {"type": "string"}
_INT = {"type": "integer"}
_VEC = {"type": "array", "items": _NUM}
_MATRIX = {"type": "array", "items": _VEC}
_POSE = {"type": "array", "minItems": 4, "maxItems": 4,
         "items": {"type": "array", "minItems": 4, "maxItems": 4, "items": _NUM},
         "description": "4x4 homogeneous transform, metres"}
_NULLABLE_POSE = {"anyOf": [_POSE, {"type": "null"}]}
_ARM = {"type": "string", "enum": ["left", "right"]}


def _obj(title: str, description: str, properties: dict, required: list[str] | None = None, **extra) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": description,
            "type": "object", "properties": properties, "required": list(required or properties), **extra}


_TRAJECTORY_BODY = {"name": _STR, "kind": _STR, "joint_names": {"type": "array", "items": _STR},
                    "duration_s": _NUM, "t": _VEC, "q": _MATRIX, "qd": _MATRIX, "qdd": _MATRIX}

SCHEMAS: dict[str, dict] = {
    "assembly_cell.EventData": _obj(
        "assembly_cell.EventData", "Structured data of the foxglove.Log event with the same sequence number",
        {"sequence": _INT, "stage": _STR, "data": {"type": "object"}}),
    "assembly_cell.Plan": _obj(
        "assembly_cell.Plan", "An integrated plan (planner.plan.PlanResult.to_dict, docs/plan-format.md)",
        {"schema_version": _INT, "status": {"type": "string", "enum": ["solved", "infeasible", "timeout",
                                                                      "invalid_input"]},
         "reason": _STR, "joint_names": {"type": "array", "items": _STR},
         "base": {"type": ["string", "null"]},
         "parts": {"type": "object", "additionalProperties": {"type": "object"}},
         "segments": {"type": "array", "items": {
             "type": "object", "required": ["arm", "kind", "path", "part", "held", "X_GP", "gripper_after"],
             "properties": {"arm": _ARM, "kind": _STR, "path": _MATRIX, "part": {"type": ["string", "null"]},
                            "held": {"type": "boolean"}, "X_GP": _NULLABLE_POSE,
                            "gripper_after": {"enum": ["open", "close", None]}, "label": _STR}}},
         "trace": {"type": "array", "items": {"type": "object"}},
         "initial_poses": {"type": "object", "additionalProperties": _POSE},
         "final_poses": {"type": "object", "additionalProperties": _POSE},
         "q_start": {"anyOf": [_VEC, {"type": "null"}]},
         "timed": {"anyOf": [{"type": "null"}, {"type": "object", "required": ["format", "motions",
                                                                              "gripper_events"]}]}},
        required=["schema_version", "status", "reason", "joint_names", "segments", "initial_poses"]),
    "assembly_cell.Provenance": _obj(
        "assembly_cell.Provenance", "What produced the log: project version, effective cell config, planner options",
        {"version": {"type": "string"}, "cell_file": {"type": "string"}, "cell_config": {"type": "object"},
         "planner_options": {"type": "object"}}, ["version", "cell_config", "planner_options"]),
    "assembly_cell.TeachFile": _obj(
        "assembly_cell.TeachFile", "The taught relative pose X_AB of the second part in the first part's frame",
        {"X_AB": _POSE, "info": {"type": "object"}, "path": _STR}, required=["X_AB"]),
    "assembly_cell.Detections": _obj(
        "assembly_cell.Detections", "Markers found in one camera frame and the part poses estimated from them",
        {"stamp_ns": _INT, "frame_id": _STR,
         "markers": {"type": "array", "items": {"type": "object", "required": ["id", "corners_px"],
                                                "properties": {"id": _INT, "corners_px": _MATRIX}}},
         "parts": {"type": "object", "additionalProperties": {
             "type": "object", "required": ["found", "X_CP"],
             "properties": {"found": {"type": "boolean"}, "reason": _STR, "X_CP": _NULLABLE_POSE,
                            "marker_ids": {"type": "array", "items": _INT}}}}},
        required=["markers"]),
    "assembly_cell.PartPoses": {
        "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "assembly_cell.PartPoses",
        "description": "Each part's pose X_WP found by perception (or why it was not found)", "type": "object",
        "additionalProperties": {"type": "object", "required": ["found", "X_WP"],
                                 "properties": {"found": {"type": "boolean"}, "reason": _STR,
                                                "X_WP": _NULLABLE_POSE}}},
    "assembly_cell.Trajectory": _obj(
        "assembly_cell.Trajectory", "A timed joint trajectory sent to the robot (rad, rad/s, rad/s^2, s)",
        {"step": _INT, **_TRAJECTORY_BODY}),
    "assembly_cell.TrajectoryReply": _obj(
        "assembly_cell.TrajectoryReply", "How the robot ended a trajectory (or the driver error)",
        {"step": _INT, "name": _STR, "status": _STR, "message": _STR, "elapsed_s": {"type": ["number", "null"]}},
        required=["step", "status", "message"]),
    "assembly_cell.GripperEvent": _obj(
        "assembly_cell.GripperEvent",
        "A gripper action and the robot's joint state when it was sent (on /robot/preshape: the jaws opened to "
        "opening_m before an approach or a take)",
        {"step": _INT, "arm": _ARM, "command": {"enum": ["open", "close"]}, "state": _STR,
         "message": _STR, "joint_state": {"type": "object"}, "preshape": {"type": "boolean"}, "opening_m": _NUM},
        required=["step"]),
    "assembly_cell.ExecutionReport": _obj(
        "assembly_cell.ExecutionReport", "The executor's report of the whole run",
        {"status": _STR, "message": _STR, "failed_step": {"type": ["integer", "null"]},
         "steps": {"type": "array", "items": {"type": "object"}},
         "states_at_gripper": {"type": "array", "items": {"type": "object"}}}),
    "assembly_cell.RecordingReference": _obj(
        "assembly_cell.RecordingReference", "A recording used by the run but not copied into the log",
        {"path": _STR, "size_bytes": _INT, "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$"}}),
    "assembly_cell.ClosedLoopEvent": {**_obj(
        "assembly_cell.ClosedLoopEvent",
        "A closed-loop look (checkpoint pick, lift, handover or assembled) or a re-plan",
        {"checkpoint": {"enum": ["pick", "lift", "handover", "assembled"]}, "part": {"type": ["string", "null"]},
         "arm": _ARM,
         "segment": _INT, "parts": {"type": "object"}, "error_mm": _NUM, "error_deg": _NUM,
         "slipped": {"type": "boolean"}, "seen_in_hand": {"type": "boolean"}, "status": _STR, "X_AB_seen": _POSE,
         "replan": {"anyOf": [{"type": "boolean"}, {"type": "object", "required": ["reason", "status"]}]}}),
        "required": [], "minProperties": 1},      # a look (checkpoint ...) or a re-plan ({"replan": {...}})
    "std_msgs/msg/String": _obj("std_msgs/msg/String", "A string (here: the robot's URDF)", {"data": _STR}),
}
