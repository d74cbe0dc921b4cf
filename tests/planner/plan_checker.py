"""An independent re-validation of an integrated plan, written from the physics of the task, not the planner.

It replays the plan segment by segment on its own state (configuration, where each part is, which hand holds
what) and checks:
  - every segment starts exactly where the previous one ended, and only the segment's arm moves;
  - every waypoint is inside the joint limits; every segment, interpolated here so that no joint moves more than
    `max_step_rad` and the moving TCP no more than `max_tcp_step_m` between checked states, is collision-free in a
    fresh zero-clearance workspace with the parts where this replay says they are;
  - the gripper closes only with part material between the pads (rays along the closing axis), and the part then
    follows the hand rigidly with X_GP taken from forward kinematics at the closing configuration — the plan's
    own X_GP is compared against it; a part moves only while held;
  - a hand-over: a hand may close on a part the other hand holds; nothing moves while both hold it; the first
    hand then opens (a segment's `gripper_before`) and the part stays with the second;
  - a released part rests on the table (lowest point at the table height) or is the second part assembled;
  - the final poses equal the base's goal composed with the relative pose, and the plan's `final_poses`.
With `assembled_poses` (every part's pose in the first part's frame, three or more parts) "assembled" means at
that relation to another part, and at the end every part stands at it relative to the base.
Nothing from `planner.integrated` is used; the collision world and the robot model are the shared ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import trimesh

from planner.collision import CollisionWorld
from planner.plan import PlanResult
from planner.robot import Arm, RobotModel


@dataclass
class CheckReport:
    """What the replay found: errors (empty when the plan is valid), how much was checked, where parts ended."""

    errors: list[str] = field(default_factory=list)
    states_checked: int = 0
    grasps_closed: int = 0
    releases: int = 0
    handovers: int = 0
    final_poses: dict[str, np.ndarray] = field(default_factory=dict)
    max_joint_step_rad: float = 0.0
    max_tcp_step_m: float = 0.0
    timed_samples_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.errors

    def __str__(self) -> str:
        head = (f"{self.states_checked} states, {self.grasps_closed} grasps, {self.releases} releases checked; "
                f"largest steps {self.max_joint_step_rad:.4f} rad / {self.max_tcp_step_m * 1e3:.2f} mm")
        return head if self.ok else head + "\n  " + "\n  ".join(self.errors[:20])


class _Fail(Exception):
    pass


class PlanChecker:
    """Replays a plan on a fresh zero-clearance workspace; `check(plan)` returns a `CheckReport`."""

    def __init__(self, robot: RobotModel, world: CollisionWorld, order: tuple[str, str], X_AB: np.ndarray,
                 max_step_rad: float = 0.01, max_tcp_step_m: float = 0.005, pose_tol_m: float = 1e-6,
                 rest_tol_m: float = 1.5e-3, width_tol_m: float = 2e-3,
                 assembled_poses: dict[str, np.ndarray] | None = None):
        self.robot, self.world, self.order = robot, world, tuple(order)
        self.X_AB = None if X_AB is None else np.asarray(X_AB, float)
        self.assembled = None if assembled_poses is None else {k: np.asarray(v, float)
                                                               for k, v in assembled_poses.items()}
        self.max_step, self.max_tcp = max_step_rad, max_tcp_step_m
        self.pose_tol, self.rest_tol, self.width_tol = pose_tol_m, rest_tol_m, width_tol_m
        self.data = robot.new_data()
        self.meshes: dict[str, trimesh.Trimesh] = dict(world.part_meshes)

    # -- kinematics ------------------------------------------------------------------------------------------
    def _tcp(self, arm: Arm, q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(self.robot.model, self.data, np.asarray(q, float))
        return self.data.oMf[self.robot.tcp_frame[arm]].homogeneous.copy()

    def _dense(self, arm: Arm, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """States from a (excluded) to b (included), linear in joint space, fine enough in joints and TCP."""
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / self.max_step)))
        while True:
            s = np.arange(0, n + 1) / n
            states = a + s[:, None] * (b - a)
            p = np.stack([self._tcp(arm, q)[:3, 3] for q in states])
            steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
            if steps.max(initial=0.0) <= self.max_tcp or n > 4096:
                self.report.max_tcp_step_m = max(self.report.max_tcp_step_m, float(steps.max(initial=0.0)))
                self.report.max_joint_step_rad = max(self.report.max_joint_step_rad,
                                                     float(np.max(np.abs(b - a)) / n))
                return states[1:]
            n *= 2

    # -- the part between the pads ------------------------------------------------------------------------------
    def _material_between_pads(self, part: str, X_WP: np.ndarray, X_WG: np.ndarray, opening: float) -> float:
        """Width (m) of the part along y_G between the open pads; raises _Fail when nothing is between them."""
        mesh = self.meshes[part]
        X_PG = np.linalg.inv(X_WP) @ X_WG
        centre, y = X_PG[:3, 3], X_PG[:3, 1]
        half = opening / 2.0 + 1e-4
        hits = []
        for sign in (1.0, -1.0):
            origin = centre + sign * half * y
            locs, _, _ = mesh.ray.intersects_location([origin], [-sign * y])
            d = np.linalg.norm(locs - origin, axis=1) if len(locs) else np.zeros(0)
            d = d[d <= 2 * half]
            if not len(d):
                raise _Fail(f"gripper closes on {part} but no part surface lies between the pads "
                            f"(opening {opening * 1e3:.1f} mm)")
            hits.append(float(d.min()))
        width = 2 * half - sum(hits)
        if width <= 0:
            raise _Fail(f"gripper closes on {part} with the pads outside the part (width {width * 1e3:.1f} mm)")
        return width

    def _resting(self, part: str, X_WP: np.ndarray, poses: dict[str, np.ndarray]) -> str:
        """Where a released part rests: 'table' or 'assembled'; raises _Fail when it would float or sink."""
        z = (self.meshes[part].vertices @ X_WP[:3, :3].T + X_WP[:3, 3])[:, 2].min()
        if abs(z - self.world.table.height_m) <= self.rest_tol:
            return "table"
        if self.assembled is not None:
            for other, X_WO in poses.items():
                if other == part:
                    continue
                X_expect = X_WO @ np.linalg.inv(self.assembled[other]) @ self.assembled[part]
                if np.abs(X_expect - X_WP).max() <= 1e-4:
                    return "assembled"
            raise _Fail(f"{part} released at a pose that is neither on the table (lowest point {z:.4f} m) nor "
                        f"assembled on another part")
        a, b = self.order
        if part == b and a in poses:
            X_expect = poses[a] @ self.X_AB
        elif part == a and b in poses:
            X_expect = poses[b] @ np.linalg.inv(self.X_AB)
        else:
            X_expect = None
        if X_expect is not None and np.abs(X_expect - X_WP).max() <= 1e-4:
            return "assembled"
        raise _Fail(f"{part} released at a pose that is neither on the table (lowest point {z:.4f} m, table "
                    f"{self.world.table.height_m} m) nor assembled on the other part")

    # -- the replay -----------------------------------------------------------------------------------------------
    def check(self, plan: PlanResult, timed: bool = False) -> CheckReport:
        """Replay the plan; with `timed`, also every sample of its timed motions (`plan.timed`) in the same scenes:
        inside the joint limits and the URDF velocity limits, collision-free, starting and ending on the path."""
        self.report = CheckReport()
        self.timed = None
        try:
            if timed:
                self.timed = self._timed_motions(plan)
            self._replay(plan)
        except _Fail as exc:
            self.report.errors.append(str(exc))
        return self.report

    def _err(self, msg: str) -> None:
        self.report.errors.append(msg)
        if len(self.report.errors) >= 20:
            raise _Fail("too many errors; stopped")

    def _replay(self, plan: PlanResult) -> None:
        robot, ws = self.robot, self.world.workspace(0.0)
        lo, hi = robot.lower - 1e-9, robot.upper + 1e-9
        poses = {k: np.asarray(v, float).copy() for k, v in plan.initial_poses.items()}
        held: dict[str, dict[Arm, np.ndarray]] = {}   # part -> {arm: X_GP from FK at closing}, closing order
        for name in self.world.part_names:
            ws.place_part(name, poses[name])
        q = np.asarray(plan.q_start, float).copy()
        if not np.all((q >= lo) & (q <= hi)):
            raise _Fail("q_start is outside the joint limits")
        if ws.in_collision(q):
            raise _Fail(f"q_start collides: {ws.check(q)}")
        opening = {arm: robot.gripper.max_opening_m for arm in Arm}
        for i, seg in enumerate(plan.segments):
            tag = f"segment {i} ({seg.kind.value}, {seg.arm.value}, {seg.label!r})"
            if seg.gripper_before == "open":
                self._open(tag, seg.arm, q, poses, held, ws)
            elif seg.gripper_before is not None:
                self._err(f"{tag}: unknown gripper action before it {seg.gripper_before!r}")
            both = [p for p, hands in held.items() if len(hands) > 1]
            if both:
                self._err(f"{tag}: moves while both hands hold {both}")
            path = np.asarray(seg.path, float)
            if path.ndim != 2 or path.shape[1] != robot.nq or len(path) < 1 or not np.all(np.isfinite(path)):
                raise _Fail(f"{tag}: path is not a finite (M, {robot.nq}) array")
            if np.abs(path[0] - q).max() > 1e-9:
                self._err(f"{tag}: starts {np.abs(path[0] - q).max():.2e} rad away from where the last one ended")
            others = np.setdiff1d(np.arange(robot.nq), robot.arm_indices[seg.arm])
            if np.abs(path[:, others] - q[others]).max() > 1e-12:
                self._err(f"{tag}: joints outside the {seg.arm.value} arm move")
            bad = np.flatnonzero(np.any((path < lo) | (path > hi), axis=1))
            if bad.size:
                self._err(f"{tag}: waypoint {bad[0]} outside the joint limits")
            mine = [p for p, hands in held.items() if seg.arm in hands]
            if seg.held != bool(mine) or (mine and seg.part not in mine):
                self._err(f"{tag}: plan says held={seg.held} for {seg.part}, replay holds {mine}")
            if mine:
                if abs(seg.opening_m - opening[seg.arm]) > self.width_tol:
                    self._err(f"{tag}: plan holds {mine[0]} at {seg.opening_m * 1e3:.1f} mm, the part is "
                              f"{opening[seg.arm] * 1e3:.1f} mm wide between the pads")
                ws.set_opening(seg.arm, opening[seg.arm])
            else:
                if not (0.0 < seg.opening_m <= robot.gripper.max_opening_m + 1e-12):
                    self._err(f"{tag}: jaw opening {seg.opening_m} m outside the stroke")
                opening[seg.arm] = min(seg.opening_m, robot.gripper.max_opening_m)
                ws.set_opening(seg.arm, opening[seg.arm])
            states = [path[0]]
            for a, b in zip(path[:-1], path[1:]):
                states.extend(self._dense(seg.arm, a, b))
            for k, qs in enumerate(states):
                self.report.states_checked += 1
                if ws.in_collision(qs):
                    self._err(f"{tag}: collision at dense state {k}/{len(states)}: {ws.check(qs)}")
                    break
            if self.timed is not None:
                self._check_timed(tag, i, seg, path, ws, lo, hi)
            q = path[-1].copy()
            self._q_now = q
            X_WG = self._tcp(seg.arm, q)
            if seg.gripper_after == "close":
                self._close(tag, seg, X_WG, poses, held, opening, ws)
            elif seg.gripper_after == "open":
                self._open(tag, seg.arm, q, poses, held, ws)
            elif seg.gripper_after is not None:
                self._err(f"{tag}: unknown gripper action {seg.gripper_after!r}")
        if held:
            self._err(f"the plan ends with {sorted(held)} still held")
        self.report.final_poses = poses
        self._final(plan, poses)

    def _timed_motions(self, plan: PlanResult) -> list[dict]:
        if not plan.timed or len(plan.timed.get("motions", [])) != len(plan.segments):
            raise _Fail(f"the plan carries {len((plan.timed or {}).get('motions', []))} timed motions for "
                        f"{len(plan.segments)} segments")
        motions = plan.timed["motions"]
        for a, b in zip(motions[:-1], motions[1:]):
            if b["t_start_s"] < a["t_start_s"] + a["duration_s"] - 1e-9:
                raise _Fail(f"timed motion {b['name']} starts before {a['name']} ends")
        return motions

    def _check_timed(self, tag, i, seg, path, ws, lo, hi) -> None:
        """Every timed sample of segment i: the moving arm's joints only, limits, collisions, on the path's ends."""
        m = self.timed[i]
        idx = [self.robot.joint_names.index(n) for n in m["joint_names"]]
        if sorted(idx) != sorted(self.robot.arm_indices[seg.arm].tolist()):
            self._err(f"{tag}: the timed motion moves {m['joint_names']}, not the {seg.arm.value} arm")
            return
        q_arm, qd = np.asarray(m["q"], float), np.asarray(m["qd"], float)
        if np.abs(q_arm[0] - path[0, idx]).max() > 1e-6 or np.abs(q_arm[-1] - path[-1, idx]).max() > 1e-6:
            self._err(f"{tag}: the timed motion does not start and end where the path does")
        vmax = self.robot.velocity_limit[idx]
        if np.any(np.abs(qd) > vmax * (1 + 1e-6)):
            self._err(f"{tag}: timed velocity {np.abs(qd).max():.3f} rad/s beyond the URDF limit")
        q = path[0].copy()
        for k, row in enumerate(q_arm):
            q[idx] = row
            self.report.timed_samples_checked += 1
            if np.any((q < lo) | (q > hi)):
                self._err(f"{tag}: timed sample {k} outside the joint limits")
                return
            if ws.in_collision(q):
                self._err(f"{tag}: collision at timed sample {k}/{len(q_arm)}: {ws.check(q)}")
                return

    def _where(self, part: str, q: np.ndarray, poses, held) -> np.ndarray:
        """The part's pose now: where it rests, or where the hand holding it carries it."""
        if held.get(part):
            arm, X_GP = next(iter(held[part].items()))
            return self._tcp(arm, q) @ X_GP
        return poses[part]

    def _close(self, tag, seg, X_WG, poses, held, opening, ws) -> None:
        if seg.part not in self.world.part_names:
            raise _Fail(f"{tag}: closes on {seg.part!r}, which is not a part ({self.world.part_names})")
        if seg.arm in held.get(seg.part, {}) or any(seg.arm in hands for hands in held.values()):
            raise _Fail(f"{tag}: closes on {seg.part!r} with a hand that already holds a part")
        q = self._q_now
        X_WP = self._where(seg.part, q, poses, held)
        width = self._material_between_pads(seg.part, X_WP, X_WG, opening[seg.arm])
        if width > self.robot.gripper.max_opening_m:
            raise _Fail(f"{tag}: {seg.part} is {width * 1e3:.1f} mm wide between the pads, beyond the stroke")
        X_GP = np.linalg.inv(X_WG) @ X_WP
        if seg.X_GP is not None and np.abs(np.asarray(seg.X_GP) - X_GP).max() > 1e-6:
            self._err(f"{tag}: the plan's X_GP differs from forward kinematics by "
                      f"{np.abs(np.asarray(seg.X_GP) - X_GP).max():.2e}")
        held.setdefault(seg.part, {})[seg.arm] = X_GP
        opening[seg.arm] = width
        ws.attach_part(seg.part, seg.arm, X_GP)
        self.report.grasps_closed += 1

    def _open(self, tag, arm: Arm, q: np.ndarray, poses, held, ws) -> None:
        """`arm` lets go: the part stays in the other hand if one holds it, else it must rest."""
        mine = [p for p, hands in held.items() if arm in hands]
        if not mine:
            raise _Fail(f"{tag}: opens the {arm.value} gripper while holding nothing")
        part = mine[0]
        X_WP = self._tcp(arm, q) @ held[part].pop(arm)
        if held[part]:              # a hand-over: the part rides on in the other hand
            other, X_GP = next(iter(held[part].items()))
            if np.abs(self._tcp(other, q) @ X_GP - X_WP).max() > 1e-6:
                self._err(f"{tag}: the two hands disagree on where {part} is")
            ws.attach_part(part, other, X_GP)
            self.report.handovers += 1
            return
        del held[part]
        poses[part] = X_WP
        ws.place_part(part, poses[part])
        self._resting(part, poses[part], poses)
        self.report.releases += 1

    def _final(self, plan: PlanResult, poses: dict[str, np.ndarray]) -> None:
        if self.assembled is not None:
            self._final_n(plan, poses)
            return
        a, b = self.order
        if plan.base not in (a, b):
            raise _Fail(f"plan base {plan.base!r} is not one of {self.order}")
        other = b if plan.base == a else a
        X_rel = self.X_AB if plan.base == a else np.linalg.inv(self.X_AB)
        X_expect = poses[plan.base] @ X_rel
        dp = np.linalg.norm(poses[other][:3, 3] - X_expect[:3, 3])
        dR = np.abs(poses[other][:3, :3] - X_expect[:3, :3]).max()
        if dp > self.pose_tol or dR > self.pose_tol:
            self._err(f"{other} ends {dp:.2e} m / {dR:.2e} (rotation) away from its assembled pose on {plan.base}")
        for name, X in plan.final_poses.items():
            d = np.abs(np.asarray(X) - poses[name]).max()
            if d > self.pose_tol:
                self._err(f"plan.final_poses[{name!r}] differs from the replay by {d:.2e}")

    def _final_n(self, plan: PlanResult, poses: dict[str, np.ndarray]) -> None:
        """Every part at its assembled pose relative to the base, and the plan's final poses as replayed."""
        if plan.base not in self.assembled:
            raise _Fail(f"plan base {plan.base!r} is not one of {list(self.assembled)}")
        X_W1 = poses[plan.base] @ np.linalg.inv(self.assembled[plan.base])
        for name, X_1P in self.assembled.items():
            X_expect = X_W1 @ X_1P
            dp = np.linalg.norm(poses[name][:3, 3] - X_expect[:3, 3])
            dR = np.abs(poses[name][:3, :3] - X_expect[:3, :3]).max()
            if dp > self.pose_tol or dR > self.pose_tol:
                self._err(f"{name} ends {dp:.2e} m / {dR:.2e} (rotation) away from its assembled pose on {plan.base}")
        for name, X in plan.final_poses.items():
            d = np.abs(np.asarray(X) - poses[name]).max()
            if d > self.pose_tol:
                self._err(f"plan.final_poses[{name!r}] differs from the replay by {d:.2e}")
