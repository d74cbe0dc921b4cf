"""The batched IK's hand-written chain kinematics against pinocchio: TCP poses and world-frame Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from planner.ik import ArmChain
from planner.robot import Arm


@pytest.mark.parametrize("arm", [Arm.RIGHT, Arm.LEFT])
@pytest.mark.parametrize("free_torso", [False, True])
def test_chain_pose_and_jacobian_match_pinocchio(robot, q_init, arm, free_torso):
    """At 20 random configurations inside the limits, pose within 1e-9 m and Jacobian within 1e-9 of pinocchio's."""
    chain = ArmChain(robot, arm, free_torso=free_torso)
    rng = np.random.default_rng(3)
    lo, hi = robot.lower[chain.q_indices], robot.upper[chain.q_indices]
    qc = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0), size=(20, len(chain.q_indices)))
    T, J = chain.fk(qc)
    active = chain.q_indices[chain.active]
    data = robot.new_data()
    for k in range(len(qc)):
        q = q_init.copy()
        q[chain.q_indices] = qc[k]
        assert np.allclose(T[k], robot.fk_tcp(arm, q, data), atol=1e-9)
        J_pin = robot.tcp_jacobian(arm, q, data)            # LOCAL_WORLD_ALIGNED: linear rows at the TCP, world axes
        assert np.allclose(J[k], J_pin[:, active], atol=1e-9)
        assert J[k].shape[1] == (7 if free_torso else 6)


def test_chain_jacobian_matches_finite_differences(robot, q_init):
    """Each Jacobian column moves the TCP as a central difference of FK does (1e-6 rad step)."""
    chain = ArmChain(robot, Arm.RIGHT)
    qc = q_init[chain.q_indices][None, :].copy()
    _, J = chain.fk(qc)
    h = 1e-6
    for col, k in enumerate(np.flatnonzero(chain.active)):
        qp, qm = qc.copy(), qc.copy()
        qp[0, k] += h
        qm[0, k] -= h
        Tp, _ = chain.fk(qp, want_jacobian=False)
        Tm, _ = chain.fk(qm, want_jacobian=False)
        v = (Tp[0, :3, 3] - Tm[0, :3, 3]) / (2 * h)
        dR = (Tp[0, :3, :3] - Tm[0, :3, :3]) / (2 * h) @ Tp[0, :3, :3].T
        w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        assert np.allclose(J[0, :3, col], v, atol=1e-6)
        assert np.allclose(J[0, 3:, col], w, atol=1e-6)
