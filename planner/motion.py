"""Joint-space motions of one arm: straight segment first, then the arm's roadmap if one is given, else OMPL
RRTConnect, then a dense re-check.

`plan_joint_motion` moves the 6 joints of one arm between two full configurations (the other arm and the torso
stay where they are; the workspace carries part poses, attachments and jaw openings). A `planner.roadmap.Roadmap`
of the static cell answers most queries that the straight segment does not, checking only the edges it uses in
the current scene (deterministic: no OMPL random state involved). The planning checker
inflates robot pairs by a clearance margin and checks motions at OMPL resolution `resolution` (a fraction of the
space extent); the path, shortcut by a fixed amount of simplification (no time bound, so the load cannot change
it), is then re-checked without the margin at ≤ `dense_step_rad` per joint (OMPL's default resolution, 0.01 of the
14.7 rad extent, lets simplified paths graze obstacles).
`check_path` is that dense check, reusable by an independent plan checker.

Determinism: OMPL draws every planner/simplifier RNG seed from one process-wide generator seeded once by
`configure_ompl(seed)` (a second seed cannot be applied; per-instance seeds of the planner's sampler are not
exposed by the 2.0.1 bindings, and Python subclasses of the state space are not called back). So a given seed and
the same sequence of queries in a fresh process give the same paths; a query's path may depend on how many OMPL
queries ran before it in that process. Straight-segment and roadmap answers never touch OMPL and are fully
deterministic.
No OMPL object outlives a call (OMPL objects alive at exit make nanobind report leaks); `solve()` holds the GIL,
so call this from a worker process when an event loop shares the process.
"""

from __future__ import annotations

import enum
import logging
import time
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np

from planner.collision import CollisionWorkspace, Group, PairKind
from planner.checks import LIMIT_TOL, check_configuration, limit_violation
from planner.errors import PlannerError, limit_text
from planner.roadmap import Roadmap, bisection_order, search
from planner.robot import Arm, RobotModel

log = logging.getLogger(__name__)


class MotionStatus(enum.Enum):
    """Outcome of a motion query; only EXACT carries a usable path."""

    EXACT = "exact"
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"
    TIMEOUT = "timeout"
    APPROXIMATE = "approximate"          # OMPL got only near the goal: a failure here
    INVALID_PATH = "invalid_path"        # every planned path failed the dense re-check
    IK_FAILED = "ik_failed"              # linear motion: a step of the line has no IK solution
    JOINT_JUMP = "joint_jump"            # linear motion: IK jumped branches between two steps
    COLLISION = "collision"              # linear motion: a step of the line collides


@dataclass(frozen=True)
class MotionOptions:
    """Limits and resolutions of a motion query (times s, distances m, angles rad)."""

    time_limit_s: float = 1.0
    clearance_m: float = 0.015           # planning margin on robot pairs; halved down to 0 if an endpoint violates it
    resolution: float = 0.003            # OMPL longestValidSegmentFraction of the joint-space extent
    dense_step_rad: float = 0.01         # re-check step: max joint change between checked configurations
    range_rad: float = 0.0               # RRTConnect extension length; 0 = OMPL default (0.2 × extent)
    replans: int = 2                     # new RRTConnect attempts when a path fails the dense re-check
    try_straight: bool = True
    seed: int = 0                        # OMPL process seed (applied by the first query in a process)

    def __post_init__(self) -> None:
        for name in ("time_limit_s", "resolution", "dense_step_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise PlannerError(f"MotionOptions.{name} = {value!r}: must be finite and > 0")
        if not (np.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise PlannerError(f"MotionOptions.clearance_m = {self.clearance_m!r}: must be finite and >= 0")
        if self.resolution > 0.05:
            raise PlannerError(f"MotionOptions.resolution = {self.resolution}: must be <= 0.05 "
                               "(0.002–0.005 keeps planned segments from clipping obstacles)")
        if self.replans < 0 or self.range_rad < 0:
            raise PlannerError(f"MotionOptions.replans = {self.replans}, range_rad = {self.range_rad}: must be >= 0")


@dataclass
class MotionResult:
    """A motion of one arm: status, full-configuration path (M, nq) (empty unless EXACT) and statistics."""

    status: MotionStatus
    arm: Arm
    path: np.ndarray                     # (M, nq) full configurations, rad
    reason: str = ""
    method: str = ""                     # "straight", "roadmap", "rrtconnect" or "linear"
    planning_time_s: float = 0.0
    validity_calls: int = 0
    clearance_m: float = 0.0             # the planning margin actually used
    pairs: tuple[tuple[str, str], ...] = ()   # colliding geometry pairs behind an invalid start/goal/step
    ompl_seed: int | None = None

    @property
    def ok(self) -> bool:
        """Whether the motion succeeded (status EXACT)."""
        return self.status is MotionStatus.EXACT


@dataclass(frozen=True)
class PathViolation:
    """Where a path first fails: segment i (path[i] → path[i+1]), fraction along it, the configuration, why."""

    segment: int
    fraction: float
    q: np.ndarray
    pairs: tuple[tuple[str, str], ...] = ()
    reason: str = ""

    def __str__(self) -> str:
        return f"segment {self.segment} at {self.fraction:.3f}: {self.reason}"


def ompl_rng_seed(seed: int) -> int:
    """The OMPL RNG seed for a planner seed >= 0: seed + 1, because OMPL silently replaces a seed of 0 by 1."""
    if int(seed) != seed or seed < 0:
        raise PlannerError(f"planner seed {seed!r} must be an integer >= 0")
    return int(seed) + 1


class _OmplProcessSeed:
    """OMPL's process-wide RNG seed: OMPL takes one seed per process, before its first planner, and ignores any
    later one. This object is the only place that seeds it and remembers which seed it got."""

    def __init__(self) -> None:
        self.seed: int | None = None       # the planner seed in effect, once seeded
        self.ignored: set[int] = set()     # later seeds already warned about

    def configure(self, seed: int) -> int:
        """Silence OMPL and seed it with `ompl_rng_seed(seed)` the first time; the planner seed in effect."""
        seed = int(seed)
        if self.seed is None:
            from ompl import util as ou
            ou.setLogLevel(ou.LogLevel.LOG_NONE)
            ou.RNG.setSeed(ompl_rng_seed(seed))
            self.seed = seed
        elif seed != self.seed and seed not in self.ignored:
            self.ignored.add(seed)
            log.warning("OMPL already seeded with %d in this process; seed %d is ignored", self.seed, seed)
        return self.seed


OMPL_SEED = _OmplProcessSeed()


def configure_ompl(seed: int = 0) -> int:
    """Silence OMPL and seed its process-wide RNG once (`OMPL_SEED`); returns the planner seed in effect."""
    return OMPL_SEED.configure(seed)


def interpolate_path(path: np.ndarray, max_step_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Densified path with ≤ max_step_rad per joint between rows, plus each row's segment index and fraction."""
    path = np.asarray(path, dtype=np.float64)
    rows, seg, frac = [path[:1]], [np.array([0])], [np.array([0.0])]
    for i in range(len(path) - 1):
        n = max(1, int(np.ceil(np.max(np.abs(path[i + 1] - path[i])) / max_step_rad)))
        s = np.arange(1, n + 1) / n
        rows.append(path[i] + s[:, None] * (path[i + 1] - path[i]))
        seg.append(np.full(n, i))
        frac.append(s)
    return np.concatenate(rows), np.concatenate(seg), np.concatenate(frac)


def check_path(workspace: CollisionWorkspace, path: np.ndarray, max_step_rad: float = 0.01,
               check_limits: bool = True) -> PathViolation | None:
    """First joint-limit or collision violation of a full-configuration path (M, nq) checked densely, or None.

    Uses the workspace as it is (its clearance, parts, attachments); interpolation is linear in joint space.
    """
    return _check_path(workspace, path, max_step_rad, check_limits)[0]


def _check_path(workspace: CollisionWorkspace, path: np.ndarray, max_step_rad: float = 0.01,
                check_limits: bool = True, waypoints_checked: bool = False) -> tuple[PathViolation | None, int]:
    """`check_path` plus the number of collision queries it made (for the planners' validity-call counts);
    `waypoints_checked` skips the path's own rows (the caller checked them in this scene already)."""
    robot = workspace.robot
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != robot.nq or len(path) == 0:
        raise PlannerError(f"path must be (M, {robot.nq}) full configurations with M >= 1; got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise PlannerError("path contains NaN/inf")
    if not (np.isfinite(max_step_rad) and max_step_rad > 0):
        raise PlannerError(f"max_step_rad = {max_step_rad!r}: must be finite and > 0")
    if check_limits:  # waypoints suffice: linear interpolation stays inside a box
        bad = np.flatnonzero(np.any((path < robot.lower - LIMIT_TOL) | (path > robot.upper + LIMIT_TOL), axis=1))
        if bad.size:
            i = int(bad[0])
            violation = limit_violation(path[i], robot.joint_names, robot.lower, robot.upper)
            return PathViolation(max(i - 1, 0), 1.0 if i else 0.0, path[i].copy(), (),
                                 limit_text(violation.joint, violation.value, violation.lower, violation.upper)), 0
    dense, seg, frac = interpolate_path(path, max_step_rad)
    rows = np.flatnonzero(frac < 1.0)[1:] if waypoints_checked else range(len(dense))
    calls = 0
    for k in rows:
        calls += 1
        if workspace.in_collision(dense[k]):
            report = workspace.check(dense[k])
            return PathViolation(int(seg[k]), float(frac[k]), dense[k].copy(), tuple(report.pairs), str(report)), calls
    return None, calls


# per world, per arm: the pairs set_motion_clearance inflates (a world's pairs never change)
_MOVING_PAIRS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def set_motion_clearance(workspace: CollisionWorkspace, arm: Arm, clearance_m: float) -> None:
    """Inflate by clearance_m only the robot pairs involving the moving arm (its links, gripper, held part).

    Pairs between bodies that do not move cannot change along the motion; a margin on them would only reject
    endpoints (the Nextage init pose has the idle arm within 2 cm of the waist).
    """
    if clearance_m == 0.0 or not (np.isfinite(clearance_m) and clearance_m > 0):
        workspace.set_clearance(clearance_m)    # (validates the value)
        return
    masks = _MOVING_PAIRS.setdefault(workspace.world, {})
    mask = masks.get(arm)
    if mask is None:
        moving = {g.gid for g in workspace.world.geoms
                  if g.arm == arm and g.group in (Group.ARM, Group.GRIPPER, Group.PART)}
        mask = np.array([kind is PairKind.ROBOT and (a in moving or b in moving)
                         for (a, b), kind in zip(workspace.world._pair_geoms, workspace.world.pair_kind)])
        masks[arm] = mask
    # what set_clearance(clearance_m) then zeroing the pairs that do not involve the arm would give, in one pass
    workspace.set_clearance(clearance_m, only=mask)


def _pairs_at(workspace: CollisionWorkspace, q: np.ndarray, clearance_m: float) -> tuple[tuple[str, str], ...]:
    workspace.set_clearance(clearance_m)
    if not workspace.in_collision(q):      # the early-exit test first: the full report only to say what collides
        return ()
    return tuple(workspace.check(q).pairs)


def plan_joint_motion(workspace: CollisionWorkspace, arm: Arm, q_start: np.ndarray, q_goal: np.ndarray,
                      options: MotionOptions = MotionOptions(),
                      roadmap: Roadmap | Callable[[], Roadmap | None] | None = None) -> MotionResult:
    """Collision-free joint path of `arm` from q_start to q_goal (full configurations, rad).

    The joints outside the arm must be equal in both; the workspace's clearance is restored on return, also
    when an error escapes. `roadmap` (of this arm, built with the other joints as they are here) is tried after
    the straight segment, within half the time limit; a callable is called only then (a roadmap built on demand).
    """
    caller_clearance = workspace.clearance_m
    try:
        return _plan_joint_motion(workspace, arm, q_start, q_goal, options, roadmap)
    finally:
        workspace.set_clearance(caller_clearance)


def _plan_joint_motion(workspace: CollisionWorkspace, arm: Arm, q_start: np.ndarray, q_goal: np.ndarray,
                       options: MotionOptions,
                       roadmap: Roadmap | Callable[[], Roadmap | None] | None = None) -> MotionResult:
    t0 = time.perf_counter()
    robot = workspace.robot
    arm = Arm.parse(arm)
    qs = check_configuration(q_start, robot.joint_names, "q_start")
    qg = check_configuration(q_goal, robot.joint_names, "q_goal")
    idx = robot.arm_indices[arm]
    others = np.setdiff1d(np.arange(robot.nq), idx)
    moved = others[np.abs(qs[others] - qg[others]) > 1e-9]
    if moved.size:
        raise PlannerError(f"plan_joint_motion moves only the {arm.value} arm; joints "
                           f"{[robot.joint_names[j] for j in moved]} differ between start and goal")
    calls = [0]

    def result(status: MotionStatus, path=None, **kw) -> MotionResult:   # plan_joint_motion restores the clearance
        return MotionResult(status, arm, np.empty((0, robot.nq)) if path is None else path,
                            planning_time_s=time.perf_counter() - t0, validity_calls=calls[0], **kw)

    clearance = options.clearance_m
    inside = all(limit_violation(q, robot.joint_names, robot.lower, robot.upper) is None for q in (qs, qg))
    if inside and clearance > 0:   # the common case first: both endpoints free with the full margin
        set_motion_clearance(workspace, arm, clearance)
        calls[0] += 2
        endpoints_clear = not workspace.in_collision(qs) and not workspace.in_collision(qg)
    else:
        endpoints_clear = False
    if not endpoints_clear:
        for q, status, what in ((qs, MotionStatus.INVALID_START, "start"), (qg, MotionStatus.INVALID_GOAL, "goal")):
            violation = limit_violation(q, robot.joint_names, robot.lower, robot.upper, what)
            if violation is not None:
                return result(status, reason=str(violation))
            pairs = _pairs_at(workspace, q, 0.0)
            calls[0] += 1
            if pairs:
                return result(status, pairs=pairs,
                              reason=f"{what} configuration collides: " + ", ".join(f"{a}↔{b}" for a, b in pairs))
        # largest margin both endpoints satisfy: the init pose, for one, sits 2 cm above the table
        while clearance > 0:
            set_motion_clearance(workspace, arm, clearance)
            calls[0] += 2
            if not workspace.in_collision(qs) and not workspace.in_collision(qg):
                break
            clearance = clearance / 2 if clearance > 0.002 else 0.0
        else:   # no margin both endpoints satisfy (the loop set the last one it tried)
            set_motion_clearance(workspace, arm, 0.0)

    if options.try_straight:
        straight = np.stack([qs, qg])
        dense, _, _ = interpolate_path(straight, options.dense_step_rad)
        free = True
        for k in bisection_order(len(dense) - 2):   # coarse to fine: a blocked line fails after a few checks
            calls[0] += 1
            if workspace.in_collision(dense[k + 1]):
                free = False
                break
        if free:  # free with the margin at the dense step implies free without it
            return result(MotionStatus.EXACT, straight, method="straight", clearance_m=clearance)

    if callable(roadmap):
        t_build = time.perf_counter()
        roadmap = roadmap()
        t0 += time.perf_counter() - t_build   # building or loading the roadmap is not the query's time
    if roadmap is not None and roadmap.arm == arm and roadmap.applies_to(robot, qs):
        # every state of the answer is checked here with the margin at the dense step, as the straight segment
        path, n_calls = search(roadmap, workspace, qs, qg, options.dense_step_rad, t0 + 0.5 * options.time_limit_s)
        calls[0] += n_calls
        if path is not None:
            return result(MotionStatus.EXACT, path, method="roadmap", clearance_m=clearance)

    seed = configure_ompl(options.seed)
    status, path, reason = _plan_rrtconnect(workspace, robot, arm, qs, qg, clearance, options, t0, calls)
    return result(status, path, method="rrtconnect", clearance_m=clearance, reason=reason, ompl_seed=seed)


def _plan_rrtconnect(workspace: CollisionWorkspace, robot: RobotModel, arm: Arm, qs: np.ndarray, qg: np.ndarray,
                     clearance: float, options: MotionOptions, t0: float,
                     calls: list[int]) -> tuple[MotionStatus, np.ndarray | None, str]:
    """RRTConnect + simplification + dense re-check, re-planning on a failed re-check; OMPL objects stay local."""
    from ompl import base as ob, geometric as og

    idx = robot.arm_indices[arm]
    lo, hi = robot.lower[idx], robot.upper[idx]
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for i in range(6):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    space.setLongestValidSegmentFraction(options.resolution)
    q_buf = qs.copy()

    def valid(state) -> bool:
        calls[0] += 1
        q_buf[idx] = state[0:6]
        return not workspace.in_collision(q_buf)

    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    start, goal = space.allocState(), space.allocState()   # our own handles: never pdef.getStartState (§3.4)
    start[0:6] = qs[idx].tolist()
    goal[0:6] = qg[idx].tolist()
    ss.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(ss.getSpaceInformation())
    if options.range_rad > 0:
        planner.setRange(options.range_rad)
    ss.setPlanner(planner)
    ss.setup()

    def to_full(states) -> np.ndarray:
        Q = np.array([s[0:6] for s in states], dtype=np.float64)
        full = np.broadcast_to(qs, (len(Q), robot.nq)).copy()
        full[:, idx] = Q
        full[0], full[-1] = qs, qg  # exact endpoints (OMPL copies them as doubles already; guard rounding)
        return full

    last_violation = ""
    try:
        for attempt in range(options.replans + 1):
            remaining = options.time_limit_s - (time.perf_counter() - t0)
            if remaining <= 0:
                break
            if attempt:
                ss.clear()
            set_motion_clearance(workspace, arm, clearance)
            status = ss.solve(remaining)
            if not ss.haveExactSolutionPath():
                if ss.haveSolutionPath():   # however late it came: RRTConnect keeps its nearest approach
                    return (MotionStatus.APPROXIMATE, None,
                            f"RRTConnect reached only near the goal within {options.time_limit_s:.3f} s "
                            f"({status.asString()}; {calls[0]} validity calls, clearance {clearance * 1000:.1f} mm)")
                return (MotionStatus.TIMEOUT, None,
                        f"no path within {options.time_limit_s:.3f} s ({status.asString()}; "
                        f"{calls[0]} validity calls, clearance {clearance * 1000:.1f} mm)")
            raw = to_full(ss.getSolutionPath().getStates())
            # a fixed amount of shortcutting (no time bound): the same seed gives the same path under any load
            simplifier = ss.getPathSimplifier()
            simplifier.simplifyMax(ss.getSolutionPath())
            del simplifier
            simplified = to_full(ss.getSolutionPath().getStates())
            workspace.set_clearance(0.0)
            for candidate in (simplified, raw):   # shortcutting pulls paths tight: fall back to the raw path
                violation, n_calls = _check_path(workspace, candidate, options.dense_step_rad)
                calls[0] += n_calls
                if violation is None:
                    return MotionStatus.EXACT, candidate, ""
                last_violation = str(violation)
            log.debug("attempt %d: planned path fails the dense re-check: %s", attempt, last_violation)
        if last_violation:
            return MotionStatus.INVALID_PATH, None, f"every planned path failed the dense re-check: {last_violation}"
        return MotionStatus.TIMEOUT, None, f"time limit {options.time_limit_s:.3f} s used up"
    finally:
        del ss, planner, start, goal, space   # no OMPL object outlives the call
