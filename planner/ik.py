"""Inverse kinematics of one arm's TCP: a single-query pinocchio solver and a batched numpy solver.

Both solve for the arm's 6 joints (optionally plus the torso joint as a 7th) with damped least squares
(Levenberg–Marquardt damping), clip to the joint limits, restart from random seeds when a solve stalls and
report, per target, a convergence flag and the position / orientation residuals. The batched solver runs the
chain's FK and Jacobian on all targets at once with numpy, because the planner filters thousands of grasps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from planner.checks import check_configuration
from planner.errors import PlannerError
from planner.robot import Arm, RobotModel


@dataclass(frozen=True)
class IKOptions:
    """Tolerances and effort of the IK solvers."""

    position_tol_m: float = 2e-5
    rotation_tol_rad: float = 2e-4
    max_iterations: int = 10
    restarts: int = 10
    damping: float = 1e-6
    max_step_rad: float = 0.4
    free_torso: bool = False
    seed: int = 0
    # a two-finger hand is symmetric under a half turn about its approach axis: accept the turned pose too
    symmetric_hand: bool = True


@dataclass
class IKResult:
    """Answers for N targets: full configurations, success flags and residuals (position m, rotation rad)."""

    q: np.ndarray              # (N, nq)
    success: np.ndarray        # (N,) bool
    position_error: np.ndarray  # (N,)
    rotation_error: np.ndarray  # (N,)
    flipped: np.ndarray | None = None  # (N,) bool: solved for the target turned by pi about z_G

    def __post_init__(self) -> None:
        if self.flipped is None:
            self.flipped = np.zeros(len(self.success), dtype=bool)

    def __len__(self) -> int:
        return len(self.success)


HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])
_DIAG6 = np.arange(6)


def _check_targets(X_WG: np.ndarray) -> np.ndarray:
    X = np.asarray(X_WG, dtype=np.float64)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[1:] != (4, 4):
        raise PlannerError(f"IK targets must be (4,4) or (N,4,4) poses; got shape {X.shape}")
    return X


def _checked_configurations(robot: RobotModel, q: np.ndarray | None, what: str,
                            n: int | None = None) -> np.ndarray | None:
    """A finite (nq,) configuration, or (n, nq) when n is given; PlannerError naming the expected shape."""
    return None if q is None else check_configuration(q, robot.joint_names, what, batch=n)


def _trace(R: np.ndarray) -> np.ndarray:
    """Traces (N,) of (N,3,3) matrices (np.trace's sum, without its overhead)."""
    return R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]


def _rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (N,3) of rotation matrices (N,3,3), robust near 0 and pi."""
    cos = np.clip((_trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(angle)
    small = sin < 1e-6
    out = np.where(small[:, None], 0.5 * w, w * (angle / np.where(small, 1.0, 2.0 * sin))[:, None])
    near_pi = small & (cos < 0)
    if np.any(near_pi):  # angle ~ pi: the skew part vanishes, let scipy find the axis
        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


class ArmChain:
    """One arm's kinematic chain from the root to the TCP, evaluated for many configurations at once."""

    def __init__(self, robot: RobotModel, arm: Arm, free_torso: bool = False):
        model = robot.model
        self.robot, self.arm = robot, arm
        tip = robot.tip_joint[arm]
        chain = []
        j = tip
        while j > 0:
            chain.append(j)
            j = model.parents[j]
        chain.reverse()
        self.joint_ids = chain
        self.q_indices = np.array([model.idx_qs[j] for j in chain])
        self.placements = np.array([model.jointPlacements[j].homogeneous for j in chain])
        self.axes = [self._axis(model.joints[j]) for j in chain]
        self._identity_rotation = [bool(np.allclose(M[:3, :3], np.eye(3))) for M in self.placements]
        self._has_offset = [bool(np.any(M[:3, 3])) for M in self.placements]
        active = np.array([model.names[j] in robot.arms[arm].joint_names for j in chain])
        torso = robot.arms[arm].torso_joint
        if free_torso and torso is not None:
            active |= np.array([model.names[j] == torso for j in chain])
        self.active = active
        tcp = model.frames[robot.tcp_frame[arm]]
        self.X_tip_tcp = tcp.placement.homogeneous
        self.lower = robot.lower[self.q_indices[active]]
        self.upper = robot.upper[self.q_indices[active]]

    @staticmethod
    def _axis(joint) -> int:
        name = joint.shortname()
        for i, tag in enumerate(("RX", "RY", "RZ")):
            if name.endswith(tag):
                return i
        raise PlannerError(f"joint type {name} is not supported by the batched IK (axis-aligned revolute joints only)")

    def fk(self, q_chain: np.ndarray, want_jacobian: bool = True):
        """TCP poses (N,4,4) and, optionally, world-frame geometric Jacobians (N,6,n_active)."""
        n = q_chain.shape[0]
        R = np.empty((n, 3, 3))
        R[:] = np.eye(3)
        p = np.zeros((n, 3))
        origins, axes = [], []
        cos, sin = np.cos(q_chain), np.sin(q_chain)
        for k in range(len(self.joint_ids)):
            M = self.placements[k]
            if self._has_offset[k]:
                t = M[:3, 3]
                p = p + (R[:, :, 0] * t[0] + R[:, :, 1] * t[1] + R[:, :, 2] * t[2])   # R @ t, cheaper
            if not self._identity_rotation[k]:
                R = R @ M[:3, :3]
            i = self.axes[k]
            if want_jacobian and self.active[k]:
                origins.append(p)
                axes.append(R[:, :, i].copy())
            # rotate about the joint's own axis i: mixes the two other columns (column b is still unchanged when
            # column a is written, so only a needs a copy)
            a, b = (i + 1) % 3, (i + 2) % 3
            c, s = cos[:, k:k + 1], sin[:, k:k + 1]
            ca, cb = R[:, :, a].copy(), R[:, :, b]
            R[:, :, a] = c * ca + s * cb
            R[:, :, b] = c * cb - s * ca
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = R @ self.X_tip_tcp[:3, :3]
        T[:, :3, 3] = p + R @ self.X_tip_tcp[:3, 3]
        T[:, 3, 3] = 1.0
        if not want_jacobian:
            return T, None
        tcp = T[:, :3, 3]
        Z = np.stack(axes, axis=2)                      # (N,3,n)
        D = tcp[:, :, None] - np.stack(origins, axis=2)
        J = np.empty((n, 6, Z.shape[2]))
        J[:, 0] = Z[:, 1] * D[:, 2] - Z[:, 2] * D[:, 1]
        J[:, 1] = Z[:, 2] * D[:, 0] - Z[:, 0] * D[:, 2]
        J[:, 2] = Z[:, 0] * D[:, 1] - Z[:, 1] * D[:, 0]
        J[:, 3:] = Z
        return T, J


class BatchIK:
    """Batched damped-least-squares IK of one arm, vectorized across targets.

    Seeds come from a library of random configurations: each target starts from the library configuration
    whose TCP pose is nearest (position plus scaled rotation), then from the next nearest, then from random
    configurations. The library depends on the fixed joints (e.g. the torso angle) and is cached per value.
    """

    LIBRARY_SIZE = 16384
    SEEDS_FROM_LIBRARY = 6

    def __init__(self, robot: RobotModel, arm: Arm, options: IKOptions = IKOptions()):
        self.robot, self.arm, self.options = robot, arm, options
        self.chain = ArmChain(robot, arm, options.free_torso)
        self._libraries: dict[tuple, tuple[np.ndarray, cKDTree]] = {}

    @staticmethod
    def _features(X: np.ndarray) -> np.ndarray:
        # 0.1 m of position ~ one unit of rotation-matrix entries
        return np.concatenate([X[:, :3, 3], 0.1 * X[:, :3, :3].reshape(-1, 9)], axis=1)

    def _library(self, qc_fixed: np.ndarray) -> tuple[np.ndarray, cKDTree]:
        key = tuple(np.round(qc_fixed, 9))
        if key not in self._libraries:
            chain = self.chain
            rng = np.random.default_rng(self.options.seed + 7919)
            act = np.flatnonzero(chain.active)
            lib = np.broadcast_to(qc_fixed, (self.LIBRARY_SIZE, len(qc_fixed))).copy()
            lib[:, act] = rng.uniform(chain.lower, chain.upper, (self.LIBRARY_SIZE, act.size))
            T, _ = chain.fk(lib, want_jacobian=False)
            if self.options.symmetric_hand:
                # index both hand turns of every configuration: one lookup then serves either turn of a target
                T = np.concatenate([T, T @ HALF_TURN_Z])
            self._libraries[key] = (lib, cKDTree(self._features(T)))
        return self._libraries[key]

    def solve(self, X_WG: np.ndarray, q_seed: np.ndarray | None = None, q_base: np.ndarray | None = None) -> IKResult:
        """Solve N TCP targets X_WG (N,4,4). `q_seed` (nq,) or (N,nq) seeds; `q_base` fixes the other joints.

        With `symmetric_hand`, each target also counts as reached when turned by pi about its approach axis z_G
        (`flipped` says which): the hand then holds the same two contacts with the fingers swapped. Every
        iteration steers each row towards whichever of the two orientations is nearer.
        """
        opt = self.options
        X = _check_targets(X_WG)
        n = X.shape[0]
        robot, chain = self.robot, self.chain
        q_seed = _checked_configurations(robot, q_seed, "IK seed q_seed", n)
        q_base = _checked_configurations(robot, q_base, "IK base configuration q_base")
        base = np.zeros(robot.nq) if q_base is None else np.asarray(q_base, dtype=float)
        finite = np.all(np.isfinite(X.reshape(n, -1)), axis=1)
        Xt = np.where(finite[:, None, None], X, np.eye(4))
        q_full = np.broadcast_to(base, (n, robot.nq)).copy()
        act = np.flatnonzero(chain.active)
        qc = q_full[:, chain.q_indices]
        lib, tree = self._library(qc[0])
        k = min(self.SEEDS_FROM_LIBRARY, self.LIBRARY_SIZE)
        # a given seed usually suffices: look the library up only when it is needed
        nearest = self._nearest_seeds(tree, Xt, k) if q_seed is None else None
        if q_seed is not None:
            seed = np.broadcast_to(np.asarray(q_seed, dtype=float), (n, robot.nq))
            qc[:, act] = seed[:, chain.q_indices[act]]
        rng = np.random.default_rng(opt.seed)
        done = ~finite
        pos_err = np.full(n, np.inf)
        rot_err = np.full(n, np.inf)
        flipped = np.zeros(n, dtype=bool)
        tol_p, tol_r = opt.position_tol_m, opt.rotation_tol_rad

        def attempt(targets: np.ndarray, q_init: np.ndarray, iterations: int) -> None:
            """Iterate one copy per (target, seed) row, then keep each target's best row."""
            rows = np.broadcast_to(qc[0], (len(targets), qc.shape[1])).copy()
            rows[:, act] = np.clip(q_init, chain.lower, chain.upper)
            pe, re, fl = np.full(len(targets), np.inf), np.full(len(targets), np.inf), np.zeros(len(targets), bool)
            self._iterate(rows, np.arange(len(targets)), Xt[targets], pe, re, fl, iterations)
            ok = (pe < tol_p) & (re < tol_r)
            score = np.where(ok, -1.0, pe + 0.1 * re)
            order = np.lexsort((score, targets))
            first = np.r_[True, targets[order][1:] != targets[order][:-1]]
            best = order[first]
            tgt = targets[best]
            better = ok[best] | (score[best] < pos_err[tgt] + 0.1 * rot_err[tgt])
            best, tgt = best[better], tgt[better]
            qc[tgt] = rows[best]
            pos_err[tgt], rot_err[tgt], flipped[tgt] = pe[best], re[best], fl[best]
            done[tgt] |= ok[best]

        # 1. every target from its own seed (given, else the nearest library pose)
        todo = np.flatnonzero(~done)
        if todo.size:
            first_seed = qc[todo][:, act] if q_seed is not None else lib[nearest[todo, 0]][:, act]
            attempt(todo, first_seed, opt.max_iterations)
        # 2. the failures from all their other near library poses at once
        ranks = np.arange(0 if q_seed is not None else 1, k)
        todo = np.flatnonzero(~done)
        if todo.size and ranks.size and opt.restarts > 0:
            if nearest is None:
                nearest = np.zeros((n, k), dtype=np.int64)
                nearest[todo] = self._nearest_seeds(tree, Xt[todo], k)
            attempt(np.repeat(todo, ranks.size), lib[nearest[todo][:, ranks].reshape(-1)][:, act], opt.max_iterations)
        # 3. what is left from random configurations, with more iterations (they start far away)
        n_random = max(0, opt.restarts - ranks.size)
        todo = np.flatnonzero(~done)
        if todo.size and n_random:
            seeds = rng.uniform(chain.lower, chain.upper, (todo.size * n_random, act.size))
            attempt(np.repeat(todo, n_random), seeds, 3 * opt.max_iterations)
        q_full[:, chain.q_indices] = qc
        success = done & finite
        pos_err[~finite] = np.inf
        rot_err[~finite] = np.inf
        return IKResult(q=q_full, success=success, position_error=pos_err, rotation_error=rot_err,
                        flipped=flipped & success)

    def _nearest_seeds(self, tree: cKDTree, Xt: np.ndarray, k: int) -> np.ndarray:
        """Library indices (N, k) of the configurations whose TCP is nearest each target (either hand turn)."""
        n = Xt.shape[0]
        # approximate neighbours are good enough for seeds and several times cheaper
        _, idx = tree.query(self._features(Xt), k=k, eps=1.0)
        return idx.reshape(n, k) % self.LIBRARY_SIZE   # a turned entry maps back to its configuration

    def _iterate(self, qc: np.ndarray, todo: np.ndarray, Xt: np.ndarray, pos_err: np.ndarray,
                 rot_err: np.ndarray, flipped: np.ndarray, iterations: int) -> None:
        """Damped least-squares iterations on the rows `todo` of `qc`, in place."""
        opt, chain = self.options, self.chain
        act = np.flatnonzero(chain.active)
        q_sub = qc[todo]
        target = Xt[todo]
        target_p, target_R = target[:, :3, 3].copy(), target[:, :3, :3].copy()
        target_turned = (target @ HALF_TURN_Z)[:, :3, :3].copy() if opt.symmetric_hand else None
        alive = np.ones(todo.size, dtype=bool)
        for _ in range(iterations):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            every = idx.size == todo.size        # all rows alive: whole arrays, no gathers
            T, J = chain.fk(q_sub if every else q_sub[idx])
            Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
            e_p = (target_p if every else target_p[idx]) - T[:, :3, 3]
            M = (target_R if every else target_R[idx]) @ Rt
            if target_turned is not None:
                # steer towards the nearer hand turn: the larger trace is the smaller rotation angle
                M_turned = (target_turned if every else target_turned[idx]) @ Rt
                turned = _trace(M_turned) > _trace(M)
                M[turned] = M_turned[turned]
                flipped[todo[idx]] = turned
            e_r = _rotation_log(M)
            re = np.linalg.norm(e_r, axis=1)
            pe = np.linalg.norm(e_p, axis=1)
            pos_err[todo[idx]], rot_err[todo[idx]] = pe, re
            ok = (pe < opt.position_tol_m) & (re < opt.rotation_tol_rad)
            alive[idx[ok]] = False
            live = ~ok
            if not np.any(live):
                break
            e = np.concatenate([e_p, e_r], axis=1)[live]
            Jl = J[live]
            lam = opt.damping + 1e-3 * np.einsum("ij,ij->i", e, e)
            A = Jl @ np.transpose(Jl, (0, 2, 1))
            A[:, _DIAG6, _DIAG6] += lam[:, None]
            dq = np.einsum("nji,nj->ni", Jl, np.linalg.solve(A, e[:, :, None])[..., 0])
            norm = np.linalg.norm(dq, axis=1, keepdims=True)
            dq *= np.minimum(1.0, opt.max_step_rad / np.maximum(norm, 1e-12))
            cells = np.ix_(idx[live], act)
            q_sub[cells] = np.clip(q_sub[cells] + dq, chain.lower, chain.upper)
        qc[todo] = q_sub


SINGLE_IK_OPTIONS = IKOptions(max_iterations=60, restarts=20)


def solve_ik(robot: RobotModel, arm: Arm, X_WG: np.ndarray, q_seed: np.ndarray | None = None,
             options: IKOptions = SINGLE_IK_OPTIONS, data: pin.Data | None = None) -> IKResult:
    """Single-target IK with pinocchio (LM on the SE(3) log error); returns a 1-element `IKResult`."""
    X = _check_targets(X_WG)
    if X.shape[0] != 1:
        raise PlannerError(f"solve_ik takes one target; got {X.shape[0]} (use BatchIK for many)")
    q_seed = _checked_configurations(robot, q_seed, "IK seed q_seed")
    result = _solve_single(robot, arm, X, q_seed, options, data)
    if options.symmetric_hand and not result.success[0] and np.all(np.isfinite(X)):
        turned = _solve_single(robot, arm, X @ HALF_TURN_Z, q_seed, options, data)
        if turned.success[0]:
            turned.flipped[0] = True
            return turned
    return result


def _solve_single(robot: RobotModel, arm: Arm, X: np.ndarray, q_seed: np.ndarray | None, options: IKOptions,
                  data: pin.Data | None) -> IKResult:
    model = robot.model
    data = data or robot.new_data()
    q0 = np.zeros(robot.nq) if q_seed is None else np.asarray(q_seed, dtype=float).copy()
    if not np.all(np.isfinite(X)):
        return IKResult(q0[None], np.array([False]), np.array([np.inf]), np.array([np.inf]))
    fid = robot.tcp_frame[arm]
    idx = robot.arm_indices[arm]
    torso = robot.arms[arm].torso_joint
    if options.free_torso and torso is not None:
        idx = np.r_[robot.q_index(torso), idx]
    lo, hi = robot.lower[idx], robot.upper[idx]
    oMdes = pin.SE3(X[0])
    rng = np.random.default_rng(options.seed)
    q = q0.copy()
    q[idx] = np.clip(q[idx], lo, hi)
    best = (np.inf, np.inf, q.copy())
    for attempt in range(options.restarts + 1):
        if attempt > 0:
            q = q0.copy()
            q[idx] = rng.uniform(lo, hi)
        for _ in range(options.max_iterations):
            pin.forwardKinematics(model, data, q)
            oMf = pin.updateFramePlacement(model, data, fid)
            pe = np.linalg.norm(X[0, :3, 3] - oMf.translation)
            re = np.linalg.norm(pin.log3(X[0, :3, :3] @ oMf.rotation.T))
            if pe + re < best[0] + best[1]:
                best = (pe, re, q.copy())
            if pe < options.position_tol_m and re < options.rotation_tol_rad:
                return IKResult(q[None], np.array([True]), np.array([pe]), np.array([re]))
            iMd = oMf.actInv(oMdes)
            err = pin.log6(iMd).vector
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)[:, idx]
            J = -pin.Jlog6(iMd.inverse()) @ J
            lam = options.damping + 1e-3 * err.dot(err)
            v = -J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), err)
            nv = np.linalg.norm(v)
            if nv > options.max_step_rad:
                v *= options.max_step_rad / nv
            q[idx] = np.clip(q[idx] + v, lo, hi)
    pe, re, q = best
    return IKResult(q[None], np.array([False]), np.array([pe]), np.array([re]))
