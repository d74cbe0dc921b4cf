"""The bridge-side trajectory check: each kind of bad trajectory is refused with a reason that names it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers import messages as m
from drivers.errors import DriverError
from drivers.limits import JointBounds, RobotLimits
from drivers.validation import trajectory_violations


def _msg(traj, **kw) -> m.TrajectoryMsg:
    if not kw:
        return m.trajectory_to_msg(traj, "t1")
    return m.TrajectoryMsg(**{**m.trajectory_to_msg(traj, "t1").model_dump(), **kw})


def _kinds(violations) -> set[str]:
    return {v.kind for v in violations}


def test_smooth_trajectory_from_the_current_state_passes(h, limits):
    q1 = h.INIT_Q.copy()
    q1[3] += 0.4
    q1[10] -= 0.3
    assert trajectory_violations(_msg(h.min_jerk(h.INIT_Q, q1, 1.2)), limits, h.INIT_Q, np.zeros(15)) == []


def test_position_limit_names_joint_sample_value_and_limit(h, limits):
    i = limits.names.index("RARM_JOINT2")            # upper limit 0
    q1 = h.INIT_Q.copy()
    q1[i] = 0.2
    v = trajectory_violations(_msg(h.min_jerk(h.INIT_Q, q1, 3.0)), limits, h.INIT_Q)
    pos = [x for x in v if x.kind == "position_high"]
    assert len(pos) == 1 and pos[0].joint == "RARM_JOINT2"
    assert pos[0].value == pytest.approx(0.2) and pos[0].limit == pytest.approx(limits.upper[i])
    assert pos[0].index == 600 and pos[0].count > 1 and "RARM_JOINT2" in pos[0].message


def test_velocity_and_acceleration_limits_are_reported_per_joint(h, limits):
    q1 = h.INIT_Q.copy()
    q1[0] += 1.5
    q1[4] += 0.2             # chest: 1.5 rad in 0.5 s is far too fast
    v = trajectory_violations(_msg(h.min_jerk(h.INIT_Q, q1, 0.5)), limits, h.INIT_Q)
    assert {(x.kind, x.joint) for x in v} >= {("velocity", "CHEST_JOINT0"), ("acceleration", "CHEST_JOINT0"),
                                               ("acceleration", "RARM_JOINT1")}
    acc = next(x for x in v if x.kind == "acceleration" and x.joint == "CHEST_JOINT0")
    assert abs(acc.value) == pytest.approx(5.7735 * 1.5 / 0.25, rel=0.01) and acc.limit == pytest.approx(3.0, rel=0.01)


def test_limit_break_between_samples_is_caught_by_the_dense_check(limits):
    # two samples 0.1 s apart, both inside the range, but the velocities make the cubic overshoot the upper limit 0
    names = ["RARM_JOINT2"]
    msg = m.TrajectoryMsg(id="x", joint_names=names, times=[0.0, 0.1, 0.2], positions=[[-0.02], [-0.001], [-0.02]],
                          velocities=[[0.0], [2.0], [0.0]], accelerations=[[0.0], [0.0], [0.0]])
    v = trajectory_violations(msg, limits, None)
    assert "position_between_samples" in _kinds(v)
    assert not {"position_high", "position_low"} & _kinds(v)


@pytest.mark.parametrize("field,index,kind", [("positions", (5, 3), "not_finite"), ("times", (7,), "not_finite")])
def test_non_finite_numbers_are_refused_with_their_place(h, limits, field, index, kind):
    d = _msg(h.min_jerk(h.INIT_Q, h.INIT_Q + 0.01, 0.5)).model_dump()
    if field == "times":
        d["times"][index[0]] = float("nan")
    else:
        d[field][index[0]][index[1]] = float("inf")
    v = trajectory_violations(m.TrajectoryMsg(**d), limits, h.INIT_Q)
    assert [x.kind for x in v] == [kind] and v[0].index == index[0]


def test_times_must_start_at_zero_and_increase(h, limits):
    d = _msg(h.min_jerk(h.INIT_Q, h.INIT_Q + 0.01, 0.5)).model_dump()
    d["times"][10] = d["times"][9]
    d["times"][20] = d["times"][19] - 0.001
    v = trajectory_violations(m.TrajectoryMsg(**d), limits, h.INIT_Q)
    assert [(x.kind, x.index) for x in v] == [("time_not_increasing", 10), ("time_not_increasing", 20)]
    d = _msg(h.min_jerk(h.INIT_Q, h.INIT_Q + 0.01, 0.5)).model_dump()
    d["times"] = [t + 0.5 for t in d["times"]]
    assert _kinds(trajectory_violations(m.TrajectoryMsg(**d), limits, h.INIT_Q)) == {"time_start"}


def test_unknown_and_duplicate_joints_list_the_valid_names(limits):
    msg = m.TrajectoryMsg(id="x", joint_names=["RARM_JOINT0", "RARM_JOINT9", "RARM_JOINT0"], times=[0, 0.1],
                          positions=[[0, 0, 0]] * 2, velocities=[[0, 0, 0]] * 2, accelerations=[[0, 0, 0]] * 2)
    v = trajectory_violations(msg, limits, None)
    assert {(x.kind, x.joint) for x in v} == {("unknown_joint", "RARM_JOINT9"), ("duplicate_joint", "RARM_JOINT0")}
    assert "LARM_JOINT5" in next(x.message for x in v if x.kind == "unknown_joint")


def test_start_must_match_the_current_state(h, limits):
    q_now = h.INIT_Q.copy()
    q_now[5] += 0.05
    v = trajectory_violations(_msg(h.min_jerk(h.INIT_Q, h.INIT_Q, 0.5)), limits, q_now)
    assert [(x.kind, x.joint) for x in v] == [("start_mismatch", "RARM_JOINT2")]
    assert v[0].value == pytest.approx(h.INIT_Q[5]) and v[0].limit == pytest.approx(q_now[5])


def test_velocities_inconsistent_with_positions_and_moving_end_are_refused(h, limits):
    d = _msg(h.min_jerk(h.INIT_Q, h.INIT_Q + 0.2, 1.0)).model_dump()
    for row in d["velocities"]:
        row[3] = 0.0                                      # claims RARM_JOINT0 never moves while its position does
    d["velocities"][-1][4] = 0.5
    d["accelerations"][-1][4] = 0.0
    v = trajectory_violations(m.TrajectoryMsg(**d), limits, h.INIT_Q)
    assert ("velocity_inconsistent", "RARM_JOINT0") in {(x.kind, x.joint) for x in v}
    assert ("end_not_at_rest", "RARM_JOINT1") in {(x.kind, x.joint) for x in v}


def test_schema_errors_name_the_field_and_the_version():
    with pytest.raises(DriverError, match="positions has 1 rows"):
        m.decode(m.TrajectoryMsg, json.dumps({"version": 1, "id": "a", "joint_names": ["J"], "times": [0, 1],
                                              "positions": [[0]], "velocities": [[0], [0]],
                                              "accelerations": [[0], [0]]}).encode())
    with pytest.raises(DriverError, match="unsupported schema version 7"):
        m.decode(m.StopMsg, b'{"version": 7}')
    with pytest.raises(DriverError, match="arm"):
        m.decode(m.GripperMsg, b'{"version": 1, "arm": "middle", "command": "open"}')


def test_state_message_round_trips(h):
    msg = m.JointStateMsg(stamp_ns=123, names=list(h.NAMES), positions=h.INIT_Q.tolist(), velocities=[0.0] * 15,
                          grippers={"left": "open", "right": "closing"}, executing="abc")
    st = m.state_from_msg(m.decode(m.JointStateMsg, m.encode(msg)))
    assert st.names == h.NAMES and np.allclose(st.positions, h.INIT_Q) and st.grippers["right"] == "closing"
    assert st.position_of(["RARM_JOINT2"])[0] == pytest.approx(-1.745329)


def test_limits_load_from_the_project_urdf_in_controller_order(h):
    lim = RobotLimits.from_urdf(h.URDF, acceleration=2.5)
    assert lim.names == h.NAMES
    i = lim.names.index("LARM_JOINT3")
    assert lim.lower[i] == pytest.approx(np.radians(-105), abs=1e-4)
    assert lim.upper[i] == pytest.approx(np.radians(165), abs=1e-4)
    assert np.all(lim.acceleration == 2.5) and np.all(lim.velocity > 1.0)


def test_limits_round_trip_through_json_and_yaml(tmp_path, limits):
    import yaml
    limits.save(tmp_path / "l.json")
    (tmp_path / "l.yaml").write_text(yaml.safe_dump(limits.to_dict()))
    assert RobotLimits.from_file(tmp_path / "l.json") == limits == RobotLimits.from_file(tmp_path / "l.yaml")


def test_bad_limits_files_say_what_is_wrong(tmp_path):
    (tmp_path / "a.json").write_text('{"joints": [{"name": "J", "lower": 1, "upper": 0, "velocity": 1}]}')
    with pytest.raises(DriverError, match="lower 1.0 must be below upper 0.0"):
        RobotLimits.from_file(tmp_path / "a.json")
    (tmp_path / "b.json").write_text('{"joints": [{"name": "J", "lower": 0, "upper": 1, "velocty": 1}]}')
    with pytest.raises(DriverError, match="needs name, lower, upper, velocity"):
        RobotLimits.from_file(tmp_path / "b.json")
    with pytest.raises(DriverError, match="unknown joints"):
        RobotLimits((JointBounds("A", 0, 1, 1),)).index(["B"])


def _doc_json_after(heading: str, text: str) -> dict:
    """The first ```json block after a heading of docs/protocol.md, parsed."""
    body = text[text.index(heading):]
    start = body.index("```json\n") + len("```json\n")
    return json.loads(body[start:body.index("```", start)])


def test_protocol_doc_trajectory_example_is_accepted_from_its_joint_state_example(h, limits):
    doc = (h.REPO / "docs" / "protocol.md").read_text()
    state = _doc_json_after("### JointState", doc)
    traj = m.TrajectoryMsg.model_validate(_doc_json_after("### Trajectory", doc))
    names = [n for n in state["names"] if n != "..."]
    assert names[0] == limits.names[0] and names[-1] == limits.names[-1] and len(state["positions"]) == 15
    assert trajectory_violations(traj, limits, np.array(state["positions"]), np.array(state["velocities"])) == []
    from drivers.keys import RobotKeys
    assert traj.velocities[0] == traj.velocities[-1] == [0.0]                        # rest to rest
    assert RobotKeys("demo").is_client(traj.client_token)                            # a token the bridge watches
