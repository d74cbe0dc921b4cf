"""Property tests: the IK's rotation log, hold ids, and the timed plan's JSON round trip."""

from __future__ import annotations

import pytest
import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from planner.ik import _rotation_log
from planner.realize import grasp_of, hold_of, is_turned
from planner.trajectory import GripperCommand, GripperEvent, PathKind, PlannedTrajectory, TimedPlan, TimedTrajectory

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
rotvecs = arrays(np.float64, 3, elements=st.floats(-1.0, 1.0, allow_nan=False))


@settings(max_examples=300, deadline=None)
@given(axis=rotvecs, angle=st.floats(0.0, np.pi, allow_nan=False))
def test_rotation_log_is_the_inverse_of_exp_up_to_pi(axis, angle):
    """exp(log(R)) == R for every rotation, including angles at and near 0 and pi."""
    n = np.linalg.norm(axis)
    w = axis / n * angle if n > 1e-3 else np.zeros(3)
    R = Rotation.from_rotvec(w).as_matrix()
    v = _rotation_log(R[None])[0]
    assert np.linalg.norm(v) <= np.pi + 1e-9
    assert np.allclose(Rotation.from_rotvec(v).as_matrix(), R, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 2**40), min_size=1, max_size=20), st.lists(st.booleans(), min_size=20, max_size=20))
def test_hold_ids_round_trip(grasp_ids, turned):
    """A hold id gives back its grasp id and its hand turn; distinct (grasp, turn) pairs give distinct holds."""
    g = np.array(grasp_ids, dtype=np.int64)
    t = np.array(turned[: len(g)])
    h = hold_of(g, t)
    assert np.array_equal(grasp_of(h), g)
    assert np.array_equal(is_turned(h), t)
    assert len(set(zip(g.tolist(), t.tolist(), strict=True))) == len(set(h.tolist()))


@st.composite
def timed_plans(draw):
    dof = draw(st.integers(1, 4))
    names = tuple(f"J{i}" for i in range(dof))
    motions = []
    t0 = 0.0
    for k in range(draw(st.integers(0, 3))):
        n = draw(st.integers(1, 6))
        sample = arrays(np.float64, (n, dof), elements=finite)
        traj = TimedTrajectory(f"m{k}", draw(st.sampled_from(list(PathKind))), names,
                               np.arange(n) * 0.005, draw(sample), draw(sample), draw(sample))
        motions.append(PlannedTrajectory(t0, traj))
        t0 += traj.duration + draw(st.floats(0.0, 1.0))
    events = tuple(GripperEvent(draw(st.sampled_from(["left", "right"])), draw(st.sampled_from(list(GripperCommand))),
                                draw(st.floats(0.0, 10.0)), draw(st.floats(0.0, 2.0)))
                   for _ in range(draw(st.integers(0, 3))))
    return TimedPlan(200.0, tuple(motions), events)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(timed_plans())
def test_timed_plan_json_round_trip(plan):
    """from_json(to_json(plan)) has the same motions, samples and gripper events, to the bit."""
    back = TimedPlan.from_json(plan.to_json())
    assert back.control_rate_hz == plan.control_rate_hz
    assert len(back.motions) == len(plan.motions)
    for a, b in zip(plan.motions, back.motions, strict=True):
        assert a.t_start_s == b.t_start_s and a.trajectory.name == b.trajectory.name
        assert a.trajectory.kind == b.trajectory.kind and a.trajectory.joint_names == b.trajectory.joint_names
        for key in ("t", "q", "qd", "qdd"):
            assert np.array_equal(getattr(a.trajectory, key), getattr(b.trajectory, key))
    assert back.gripper_events == plan.gripper_events
