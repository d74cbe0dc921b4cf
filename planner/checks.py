"""The one validator for poses and the one for joint configurations the planner accepts."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from planner.errors import InvalidConfiguration, InvalidPose, JointLimitViolation

ROTATION_TOL = 1e-6     # max |R Rᵀ − I| of a rotation block
LIMIT_TOL = 1e-9        # rad of slack on the position limits


def check_pose(X: np.ndarray, name: str) -> np.ndarray:
    """X as a float64 4x4 rigid transform (m), else InvalidPose naming `name`."""
    X = np.asarray(X, dtype=np.float64)
    if X.shape != (4, 4) or not np.isfinite(X).all():
        got = X.tolist() if X.size <= 16 else X.shape
        raise InvalidPose(name, f"must be a finite 4x4 pose (m); got {got}")
    # cheap orthonormality and handedness test: this runs for every grasp the planner tries
    R = X[:3, :3]
    E = R @ R.T
    E.flat[::4] -= 1.0
    det = ((R[1, 0] * R[2, 1] - R[2, 0] * R[1, 1]) * R[0, 2] + (R[2, 0] * R[0, 1] - R[0, 0] * R[2, 1]) * R[1, 2]
           + (R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]) * R[2, 2])
    if abs(E).max() > ROTATION_TOL or det < 0:
        raise InvalidPose(name, "has a rotation block that is not a rotation matrix")
    if abs(X[3, 0]) + abs(X[3, 1]) + abs(X[3, 2]) + abs(X[3, 3] - 1.0) > ROTATION_TOL:
        raise InvalidPose(name, f"has last row {X[3].tolist()}; a rigid transform's is [0, 0, 0, 1]")
    return X


def check_configuration(q: np.ndarray, joint_names: Sequence[str], name: str, *, batch: int | None = None,
                        lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> np.ndarray:
    """q as a finite float64 (nq,) configuration (rad), or (batch, nq) when `batch` is given.

    With `lower`/`upper` also within the position limits, else JointLimitViolation naming the first joint out.
    """
    q = np.asarray(q, dtype=np.float64)
    nq = len(joint_names)
    shapes = [(nq,)] + ([(batch, nq)] if batch is not None else [])
    if q.shape not in shapes:
        raise InvalidConfiguration(name, f"has shape {q.shape}; expected {' or '.join(map(str, shapes))} "
                                         f"(rad, joints in order {list(joint_names)})")
    if not np.isfinite(q).all():
        raise InvalidConfiguration(name, f"contains NaN/inf; expected {nq} finite joint angles (rad) in order "
                                         f"{list(joint_names)}")
    if lower is not None and upper is not None:
        violation = limit_violation(q, joint_names, lower, upper, name)
        if violation is not None:
            raise violation
    return q


def limit_violation(q: np.ndarray, joint_names: Sequence[str], lower: np.ndarray, upper: np.ndarray,
                    name: str = "configuration", tol: float = LIMIT_TOL) -> JointLimitViolation | None:
    """The first joint of q ((nq,) or (M, nq), rad) outside [lower, upper] widened by `tol`, or None."""
    out = np.argwhere((q < lower - tol) | (q > upper + tol))
    if not len(out):
        return None
    j = int(out[0][-1])
    return JointLimitViolation(joint_names[j], float(q[tuple(out[0])]), float(lower[j]), float(upper[j]), name)
