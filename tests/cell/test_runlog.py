"""Run logs: every message kind reads back in order, with Foxglove schemas; a SIGKILLed writer leaves a readable
file."""

from __future__ import annotations

import base64
import io
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.exceptions import McapError
import jsonschema
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory

from cell.build import Cell
from cell.errors import CellError
from cell.progress import Progress
from cell.replay import format_story, replay_story
from cell.runlog import (
    DETECTIONS_TOPIC, EVENT_DATA_TOPIC, EVENTS_TOPIC, GRIPPER_TOPIC, JOINT_STATES_TOPIC, PLAN_TOPIC, POSES_TOPIC,
    TEACH_TOPIC, TRAJECTORY_REPLY_TOPIC, TRAJECTORY_TOPIC, LogLevel, RunLog, read_runlog,
)

REPO = Path(__file__).resolve().parents[2]
STAGES = ["start", "teach", "perceive", "plan", "time", "execute", "done"]
JOINTS = [f"RARM_JOINT{i}" for i in range(6)]


def _write_full_run(path: Path, recording: Path) -> np.ndarray:
    """A run with every message kind; returns the image written."""
    frame = np.zeros((48, 64, 3), np.uint8)
    cv2.rectangle(frame, (10, 10), (40, 30), (0, 200, 255), -1)
    with RunLog(path, metadata={"cell": "demo"}) as log:
        log.event("start", "run started", cell="demo")
        log.event("teach", "teach file loaded")
        log.json(TEACH_TOPIC, {"X_AB": np.eye(4), "info": {"parts": ("block", "peg")}, "path": "teach.yaml"})
        log.event("perceive", "perceiving")
        log.reference("/camera/recording", recording)
        log.image("/camera/image/compressed", frame, stamp_ns=1_000, frame_id="cam0")
        log.json(DETECTIONS_TOPIC, {"markers": [{"id": 3, "corners_px": np.ones((4, 2))}]})
        log.json(POSES_TOPIC, {"block": {"found": True, "reason": "", "X_WP": np.eye(4)},
                               "peg": {"found": False, "reason": "no marker", "X_WP": None}})
        log.event("plan", "planning", candidates=3)
        # the plan document's shape (planner.plan.PlanResult.to_dict): geometric segments and the timed plan
        segment = {"arm": "right", "kind": "transit", "path": np.zeros((2, 6)), "part": None, "held": False,
                   "X_GP": None, "gripper_after": None}
        log.json(PLAN_TOPIC, {"schema_version": 1, "status": "solved", "reason": "", "joint_names": JOINTS,
                              "segments": [segment, {**segment, "kind": "approach"}, segment], "initial_poses": {},
                              "raw": b"\x00\x01",
                              "timed": {"format": "timed-plan", "motions": [{"name": "approach"}, {"name": "carry"}],
                                        "gripper_events": [{"arm": "right", "command": "close"}]}})
        log.event("time", "timed 3 motions", duration_s=4.5)
        log.event("execute", "executing")
        for i in range(3):
            log.json(TRAJECTORY_TOPIC, {"step": i, "name": f"m{i}", "kind": "transit", "joint_names": JOINTS,
                                        "duration_s": 1.0, "t": [0.0, 1.0], "q": np.zeros((2, 6)),
                                        "qd": np.zeros((2, 6)), "qdd": np.zeros((2, 6))})
            for k in range(4):
                log.joint_state(2_000 + 10 * k, JOINTS, np.full(6, 0.1 * i), np.zeros(6))
            log.json(TRAJECTORY_REPLY_TOPIC, {"step": i, "name": f"m{i}", "status": "done", "message": "",
                                              "elapsed_s": 1.0})
        log.json(GRIPPER_TOPIC, {"step": 3, "arm": "right", "command": "close", "state": "closed"})
        log.event("execute", "collision margin small", level=LogLevel.WARNING, margin_m=0.004)
        log.event("done", "assembled")
    return frame


def test_full_run_reads_back_with_every_stage_kind_and_schema(tmp_path):
    recording = tmp_path / "scene.mcap"
    recording.write_bytes(b"not really a recording, but a file to point at")
    path = tmp_path / "run.mcap"
    frame = _write_full_run(path, recording)

    log = read_runlog(path)
    assert log.complete and log.truncation is None
    assert log.stages == STAGES
    assert [e.level for e in log.events].count(LogLevel.WARNING) == 1
    assert log.events[-1].message == "assembled"
    assert log.events[0].data == {"cell": "demo"}
    assert log.metadata == {"run": {"cell": "demo"}}
    assert log.topics[JOINT_STATES_TOPIC] == 12 and log.topics[TRAJECTORY_TOPIC] == 3
    assert log.schemas[EVENTS_TOPIC] == "foxglove.Log"
    assert log.schemas["/camera/image/compressed"] == "foxglove.CompressedImage"
    assert log.schemas[PLAN_TOPIC] == "assembly_cell.Plan"
    assert log.last_plan["segments"][1]["kind"] == "approach"
    assert base64.b64decode(log.last_plan["raw"]) == b"\x00\x01"
    assert log.last(TEACH_TOPIC)["X_AB"] == np.eye(4).tolist()
    assert log.last("/camera/recording")["size_bytes"] == recording.stat().st_size
    assert log.last_joint_state["position"] == pytest.approx([0.2] * 6)
    events_in_time = [e.stamp_ns for e in log.events]
    assert events_in_time == sorted(events_in_time)

    # the stock mcap reader (seeking, with CRCs) sees the same file: every JSON message valid against its stored
    # schema, and a JPEG decoded with the protobuf descriptor stored in the file
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema", "protobuf"}
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "jsonschema":
                jsonschema.Draft202012Validator(json.loads(schema.data)).validate(json.loads(message.data))
        images = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/camera/image/compressed"])]
    assert images[0].format == "jpeg" and images[0].timestamp.ToNanoseconds() == 1_000
    decoded = cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == frame.shape and np.abs(decoded.astype(int) - frame).mean() < 4


def test_replay_tells_where_the_run_finished(tmp_path):
    recording = tmp_path / "scene.mcap"
    recording.write_bytes(b"x")
    _write_full_run(tmp_path / "run.mcap", recording)
    story = replay_story(tmp_path / "run.mcap")
    assert [line["stage"] for line in story][:-1] == [
        "start", "teach", "perceive", "plan", "time", "execute", "execute", "done"]
    end = story[-1]
    assert end["message"].startswith("finished in stage done")
    assert end["data"]["planned_steps"] == 3 and end["data"]["trajectory_replies"] == {"done": 3}
    text = format_story(story)
    assert "finished in stage done: assembled" in text and "! +" in text  # the warning is marked


def test_exception_inside_the_log_is_recorded_as_abort(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError):
        with RunLog(path) as log:
            log.event("execute", "executing")
            raise RuntimeError("bridge lost")
    end = replay_story(path)[-1]
    assert end["message"] == "stopped in stage abort: RuntimeError: bridge lost"


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from cell.runlog import RunLog, TRAJECTORY_TOPIC
    with RunLog(sys.argv[1]) as log:
        log.event("start", "run started")
        log.event("plan", "planned")
        log.json(TRAJECTORY_TOPIC, {"step": 0})
        log.event("execute", "executing")
        print("ready", flush=True)
        for k in range(100000):   # bounded; the test kills the process long before the end
            log.joint_state(k, ["j0"], [0.001 * k])
            time.sleep(0.0005)
""")


@pytest.mark.slow
def test_sigkilled_writer_leaves_a_file_readable_up_to_the_kill(tmp_path):
    path = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], cwd=REPO, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(0.8)  # several flush intervals of joint states
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)

    # the stock seeking reader needs the footer the crash never wrote ...
    with open(path, "rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())
    # ... the non-seeking reader in file order reads every completed chunk, then stops at the cut one
    topics = []
    with open(path, "rb") as f:
        try:
            for _, channel, _ in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False):
                topics.append(channel.topic)
        except (McapError, ValueError, struct.error):  # the record the kill cut short
            pass
    assert topics[:7] == [EVENTS_TOPIC, EVENT_DATA_TOPIC, EVENTS_TOPIC, EVENT_DATA_TOPIC, TRAJECTORY_TOPIC,
                          EVENTS_TOPIC, EVENT_DATA_TOPIC]
    assert topics.count(JOINT_STATES_TOPIC) > 100

    log = read_runlog(path)
    assert not log.complete
    assert log.stages == ["start", "plan", "execute"]
    assert log.topics[JOINT_STATES_TOPIC] == topics.count(JOINT_STATES_TOPIC)
    end = replay_story(path)[-1]
    assert end["message"].startswith("cut off in stage execute: the log ends without a finish event")


def test_bad_input_is_refused_with_the_reason(tmp_path):
    log = RunLog(tmp_path / "never.mcap")
    assert not (tmp_path / "never.mcap").exists()  # no I/O before open()
    with pytest.raises(CellError, match="not open"):
        log.event("start", "too early")
    with RunLog(tmp_path / "run.mcap") as log:
        with pytest.raises(CellError, match="not finite JSON"):
            log.json(PLAN_TOPIC, {"cost": float("nan")})
        with pytest.raises(CellError, match="pass schema_name"):
            log.json("/unknown/topic", {})
        with pytest.raises(CellError, match="has no JSON schema"):
            log.json("/unknown/topic", {}, schema_name="assembly_cell.Unknown")
        with pytest.raises(CellError, match="velocities"):
            log.joint_state(0, JOINTS, np.zeros(5))
        with pytest.raises(CellError, match="does not exist"):
            log.reference("/camera/recording", tmp_path / "missing.mcap")
    with pytest.raises(CellError, match="does not exist"):
        read_runlog(tmp_path / "missing.mcap")


def test_progress_draws_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    with Progress("planning", stream=tty) as p:
        p.update(0.5, "grasps", force=True)
    with Progress("planning", stream=pipe) as p:
        p.update(0.5, force=True)
    assert "planning  50%" in tty.getvalue() and "planning 100%" in tty.getvalue()
    assert pipe.getvalue() == ""


@pytest.mark.slow
def test_closing_the_log_while_the_state_recorder_writes_loses_nothing_and_raises_nothing(tmp_path):
    from cell.demo import write_demo_cell
    from cell.robot_link import bridge_process, connect_driver
    from cell.workflow import _StateRecorder

    cell = Cell.load(write_demo_cell(tmp_path))
    errors = []
    old_hook = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        with bridge_process(cell, "mock") as proc, connect_driver(cell, proc=proc) as driver:
            log = RunLog(tmp_path / "run.mcap").open()
            with _StateRecorder(driver, log):
                time.sleep(0.3)
                log.close()          # the recorder is still running: its next write must not fail or corrupt
                time.sleep(0.1)
    finally:
        threading.excepthook = old_hook
    assert errors == []
    contents = read_runlog(tmp_path / "run.mcap")
    assert contents.complete and contents.topics[JOINT_STATES_TOPIC] >= 5


_KILLED_3D_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from cell.build import Cell
    from cell.runlog import RunLog
    from cell.scene3d import CellScene
    from planner.robot import Arm
    cell = Cell.load(sys.argv[2])
    scene = CellScene(cell)
    names = list(cell.robot.joint_names)
    with RunLog(sys.argv[1], metadata={"cell": sys.argv[2]}) as log:
        log.event("start", "run started")
        log.scene(scene, cell.q_rest)
        for name, X in cell.initial_poses().items():
            log.place_part(name, X)
        X_GP = np.eye(4)
        log.attach_part("peg", Arm.LEFT, X_GP)
        log.event("execute", "executing")
        print("ready", flush=True)
        for k in range(100000):   # bounded; the test kills the process long before the end
            q = np.array(cell.q_rest) + 0.0005 * k
            log.joint_state(time.time_ns(), names, q)
            time.sleep(0.002)
""")


@pytest.mark.slow
def test_sigkilled_writer_of_the_3d_view_leaves_a_log_the_viewer_plays(tmp_path):
    from cell.demo import write_demo_cell
    from cell.view import load_timeline

    cell_path = write_demo_cell(tmp_path)
    path = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_3D_WRITER, str(path), str(cell_path)], cwd=REPO,
                            stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    log = read_runlog(path)
    assert not log.complete and log.topics["/tf"] >= log.topics[JOINT_STATES_TOPIC] > 20
    scene, timeline = load_timeline(path)
    assert len(timeline.t_s) == log.topics[JOINT_STATES_TOPIC]
    # the held peg followed the left hand up to the cut: at the last state it sits at the hand (X_GP = I)
    X_hand = scene.link_poses(timeline.q[-1])["left_hand"]
    assert np.allclose(timeline.parts["peg"][-1], X_hand, atol=1e-6)
    assert not np.allclose(timeline.parts["peg"][-1], timeline.parts["peg"][0], atol=1e-3)
