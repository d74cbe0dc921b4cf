"""The physics backend: MuJoCo steps the generated cell while the bridge feeds it validated trajectories.

Sim time advances in steps of the model's timestep (<= 2 ms). With time_factor > 0 sim time runs that many times
faster than wall time; time_factor 0 runs as fast as the CPU allows while something moves (a trajectory, a
gripper, a part still settling) and pauses while everything is at rest, so an idle bridge costs no CPU and the
physics does not depend on how long the cell thinks between commands. A trajectory ends (`done`) once its last
sample's time has passed and the joints have settled on its last sample; as fast as possible, a motion or a gripper
action also waits for the parts to come to rest, so the world pauses before the next command. The physics has no
noise: commands given at rest give the same motion every time.

The state feed never waits for the physics: the loop leaves a snapshot (joints, grippers, part poses, sim time)
after every chunk of steps and after any step that ended a motion or changed a gripper (the snapshot comes out
before the end notice, so a client told `done` already has the state it ended in), and `state()`, `part_poses()`
and `sim_time_s` read the latest one without the physics lock, so the bridge publishes at its own rate however
long a step takes (a costly model, a starved CPU). The world does not move between steps, so the snapshot is the
world now (at most one chunk of sim time old). Commands and stops take the physics lock, which the loop holds for
a chunk of steps (20 ms of sim time): they wait for one chunk at most.
"""

from __future__ import annotations

import logging
import time
import threading
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from drivers.backends.base import Backend, BackendState, SafeStop, gripper_command, initial_positions
from drivers.backends.faults import FaultSwitches
from drivers.backends.sim.model import SimModel, build_model
from drivers.backends.sim.world import SimWorld
from drivers.base import GripperCommand, Hand, JointTrajectory
from drivers.errors import DriverError
from drivers.limits import RobotLimits
from drivers.messages import FaultMsg
from drivers.motion import sample

log = logging.getLogger(__name__)
CHUNK_STEPS = 10              # physics steps per lock hold and pacing decision (20 ms of sim time at 2 ms)
SETTLE_RAD = 0.002            # a trajectory is done when every joint is this close to its last sample ...
SETTLE_RAD_S = 0.01           # ... and slower than this
MAX_SETTLE_S = 1.0            # ... or this long after its last sample (then it ends done anyway; the executor checks)
FINGER_REST_M_S = 0.002       # a gripper action is done when both fingers move slower than this
SETTLE_AT_OPEN_S = 0.5       # sim time stepped at open, before anything is commanded
IDLE_POLL_S = 0.002          # as fast as possible, at rest: how often to look for a command
FD_STEP_S = 1e-3                      # sim s: the finite difference that gives the commanded path's speed
YIELD_S = 0.0003              # wall pause after each chunk when running as fast as possible
PART_REST_M_S = 0.005         # parts slower than this count as settled (for the as-fast-as-possible pacing)


class _Snapshot(NamedTuple):
    """The world after a step: joints (rad, rad/s, reference rad/s^2), gripper states, part poses X_WP (P, 4, 4) in
    part_bodies order, sim time. Replaced whole, never changed."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    grippers: dict[str, str]
    X_WP: np.ndarray
    sim_time_s: float


@dataclass
class _Gripper:
    target: str = "open"           # open | closed
    state: str = "open"
    since_s: float = 0.0           # sim time of the last command


class SimBackend(FaultSwitches, Backend):
    """The cell in MuJoCo: robot joints tracking trajectories, grippers, free parts; fault switches included."""

    has_parts = True
    robot_words = "the simulated robot"

    def __init__(self, limits: RobotLimits, world: SimWorld, initial_q: np.ndarray | None = None,
                 time_factor: float = 0.0) -> None:
        super().__init__(limits)
        if not np.isfinite(time_factor) or time_factor < 0:
            raise DriverError(f"sim: time_factor {time_factor} must be >= 0 (0: as fast as possible)")
        self.world, self.time_factor = world, time_factor
        q0, outside = initial_positions(limits, initial_q, "sim")
        if outside:       # the physics' joint ranges cannot hold a start beyond them: it starts at the nearest limit
            log.warning("sim starts outside the position limits of %s: clipped to them", outside)
        self._q0 = np.clip(q0, limits.lower, limits.upper)
        self.sm: SimModel | None = None
        self.data: mujoco.MjData | None = None
        self._ref = [self._q0.copy(), np.zeros(len(limits.names)), np.zeros(len(limits.names))]
        self._traj: JointTrajectory | None = None
        self._t = 0.0
        self._settle_t = 0.0
        self._halt = SafeStop(limits)
        self._grippers = {arm: _Gripper() for arm in world.hands}
        self._openings = {arm: world.gripper.max_opening_m for arm in world.hands}
        self._init_faults()
        self._traj_count = 0
        self._contacts: set[tuple[str, str]] = set()
        self._contact_events: list[dict] = []
        self._events_lock = threading.Lock()      # the contact events alone: taking them never waits for a step
        self._snap: _Snapshot | None = None       # the latest world, written by the physics (see the docstring)
        self._ends_due: list[tuple[str, str]] = []   # motions ended in this step: notified after its snapshot
        self._snap_due = False                    # a gripper changed in this step: snapshot after it
        self.wall_busy_s = 0.0        # wall time spent stepping while busy, and the sim time it covered
        self.sim_busy_s = 0.0

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def open(self) -> None:
        if self._thread is not None:
            return
        t = time.perf_counter()
        self.sm = build_model(self.world, self.limits.names)
        self.data = mujoco.MjData(self.sm.model)
        self._apply_friction()            # a friction switch given before open
        self._reset()
        for _ in range(int(round(SETTLE_AT_OPEN_S / self.sm.model.opt.timestep))):    # parts settle on the table
            self._step(self.sm.model.opt.timestep)
        self._publish_step()
        log.info("sim model built in %.2f s: %d bodies, %d geoms", time.perf_counter() - t, self.sm.model.nbody,
                 self.sm.model.ngeom)
        self._start_loop(self._loop, "sim-physics")

    def close(self) -> None:
        self._stop_loop(2.0)

    def _reset(self) -> None:
        m, d, sm = self.sm.model, self.data, self.sm
        mujoco.mj_resetData(m, d)
        self._part_body_ids = np.array(list(sm.part_bodies.values()), dtype=int)
        d.qpos[sm.qpos_adr] = self._q0
        for arm in self.world.hands:
            d.qpos[sm.finger_joints[arm]] = self.world.gripper.max_opening_m / 2
        self._set_ctrl()
        mujoco.mj_forward(m, d)
        self._snapshot()

    # ---- state and commands ----------------------------------------------------------------------------------
    def state(self) -> BackendState:
        """The latest snapshot, stamped now (the world has not moved since); never waits for a physics step."""
        snap = self._snap
        if snap is None:
            return BackendState(self._q0.copy(), np.zeros(len(self._q0)), np.zeros(len(self._q0)),
                                {a: "open" for a in self._grippers}, time.time_ns())
        return BackendState(snap.q.copy(), snap.v.copy(), snap.a.copy(), dict(snap.grippers), time.time_ns())

    def _snapshot(self) -> None:
        """Leave the world as it is now for the state feed (called by whoever steps, under the physics lock)."""
        d, sm = self.data, self.sm
        bodies = self._part_body_ids
        X = np.zeros((len(bodies), 4, 4))
        X[:, :3, :3] = d.xmat[bodies].reshape(-1, 3, 3)
        X[:, :3, 3] = d.xpos[bodies]
        X[:, 3, 3] = 1.0
        self._snap = _Snapshot(d.qpos[sm.qpos_adr], d.qvel[sm.dof_adr], self._ref[2].copy(),
                               {a: g.state for a, g in self._grippers.items()}, X, float(d.time))


    def start(self, traj: JointTrajectory) -> None:
        with self._lock:
            if self._traj is not None or self._halt.active:
                raise DriverError("sim: a trajectory is already running; stop it first")
            if traj.joint_names != self.names:
                raise DriverError(f"sim: trajectory joints {traj.joint_names} must be all joints {self.names} in order")
            self._traj, self._t, self._settle_t = traj, 0.0, 0.0
            self._apply_nudge()
            self._traj_count += 1

    def progress_s(self) -> float:
        return self._t            # a float written by the physics: read without waiting for its step

    def stop(self, reason: str) -> float:
        with self._lock:
            took = self._halt.begin(self._traj is not None, self._ref, self._path_velocity, "stopped", reason)
            self._traj = None
            return took

    def _path_velocity(self) -> np.ndarray:
        """The commanded path's rate of change now (not the velocity the trajectory claims)."""
        q = self._ref[0]
        return (q - sample(self._traj, self._t - FD_STEP_S)[0]) / FD_STEP_S if self._t > 0 else np.zeros_like(q)

    def gripper(self, hand: Hand, command: GripperCommand, timeout_s: float, opening_m: float | None = None) -> str:
        hand, command = gripper_command(hand, command)
        arm, command = hand.value, command.value
        if arm not in self._grippers:
            raise DriverError(f"gripper {arm}: this sim world has grippers {sorted(self._grippers)}")
        gmax = self.world.gripper.max_opening_m
        if opening_m is not None and not 0.0 < opening_m <= gmax + 1e-9:
            raise DriverError(f"gripper {arm}: opening_m {opening_m} is outside (0, {gmax}] m")
        target = "open" if command == "open" else "closed"
        with self._lock:
            g = self._grippers[arm]
            if command == "open":
                self._openings[arm] = gmax if opening_m is None else float(opening_m)
                self._maybe_topple(arm)
            g.target, g.state, g.since_s = target, "opening" if command == "open" else "closing", self.data.time
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if g.state == target:
                    return target
            time.sleep(0.002)
        raise DriverError(f"gripper {arm} did not reach {target} within {timeout_s} s")

    # ---- fault switches (test-only) --------------------------------------------------------------------------
    def check_faults(self, msg: FaultMsg) -> None:
        """The sim has drop_state, reject_next, delay_s, friction, nudge, topple, slow_step_s."""
        unsupported = [k for k in ("die_at_fraction", "joint_fault") if getattr(msg, k) is not None]
        if unsupported:
            raise DriverError(f"sim: fault switches {unsupported} exist only on the mock; the sim has drop_state, "
                              "reject_next, delay_s, friction, nudge, topple, slow_step_s")
        names = [p.name for p in self.world.parts]
        if msg.nudge is not None and msg.nudge.part not in names:
            raise DriverError(f"nudge part {msg.nudge.part!r} is unknown; valid: {names}")
        if msg.topple is not None and msg.topple not in names:
            raise DriverError(f"topple part {msg.topple!r} is unknown; valid: {names}")

    def faults_changed(self, msg: FaultMsg) -> None:
        if msg.nudge is not None:
            self._nudge_at = self._traj_count + msg.nudge.at_trajectory
        if self.sm is not None:
            self._apply_friction()

    def _apply_friction(self) -> None:
        mu = self._faults.friction if self._faults.friction is not None else self.world.friction
        m = self.sm.model
        for arm in self.world.hands:
            for i in (0, 1):
                gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{arm}_finger_{i}_geom")
                m.geom_friction[gid, 0] = mu
        for g in range(m.ngeom):          # parts too: MuJoCo takes the larger mu of a contact pair
            body = m.geom_bodyid[g]
            if m.body_jntnum[body] and m.jnt_type[m.body_jntadr[body]] == mujoco.mjtJoint.mjJNT_FREE:
                m.geom_friction[g, 0] = mu

    def _apply_nudge(self) -> None:
        nudge = self._faults.nudge
        if nudge is None or self._traj_count != getattr(self, "_nudge_at", -1):
            return
        adr = self.sm.part_qpos[nudge.part]
        self.data.qpos[adr:adr + 3] += np.asarray(nudge.xyz_m)
        if nudge.yaw_deg:
            w, x, y, z = self.data.qpos[adr + 3:adr + 7]
            R = Rotation.from_euler("z", nudge.yaw_deg, degrees=True) * Rotation.from_quat([x, y, z, w])
            x, y, z, w = R.as_quat()
            self.data.qpos[adr + 3:adr + 7] = [w, x, y, z]
        mujoco.mj_forward(self.sm.model, self.data)
        self._faults = self._faults.model_copy(update={"nudge": None})
        log.warning("fault injection: part %s nudged by %s m, %s deg", nudge.part, nudge.xyz_m, nudge.yaw_deg)

    def _maybe_topple(self, arm: str) -> None:
        """Fault `topple`: the named part, if this hand holds it, is tipped over as it is let go."""
        part = self._faults.topple
        if part is None or part not in self._held_by(arm):
            return
        dof = self.sm.part_dof[part]
        self.data.qvel[dof + 3:dof + 6] = [6.0, 0.0, 0.0]        # rad/s about x_W: it falls on its side
        self._faults = self._faults.model_copy(update={"topple": None})
        log.warning("fault injection: part %s topples as the %s hand lets go", part, arm)

    # ---- what only a simulation can tell ---------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        """Simulated time since open (s), as of the last step."""
        snap = self._snap
        return 0.0 if snap is None else snap.sim_time_s

    def part_poses(self) -> dict[str, np.ndarray]:
        """True X_WP of every part (4x4, W), as of the last step."""
        snap = self._snap
        return {} if snap is None else {n: snap.X_WP[i].copy() for i, n in enumerate(self.sm.part_bodies)}

    def take_contact_events(self) -> list[dict]:
        """Contacts that began or ended since the last call: {kind: begin|end, a, b, t_s}."""
        with self._events_lock:
            out, self._contact_events = self._contact_events, []
            return out

    def _body_label(self, body: int) -> str:
        for name, b in self.sm.part_bodies.items():
            if b == body:
                return name
        for arm, bodies in self.sm.hand_bodies.items():
            if body in bodies:
                return f"{arm}_hand"
        return "table" if body == 0 else "robot"

    def _held_by(self, arm: str) -> set[str]:
        hand = self.sm.hand_bodies[arm]
        held = set()
        d = self.data
        for c in d.contact[:d.ncon]:
            b1, b2 = self.sm.model.geom_bodyid[c.geom1], self.sm.model.geom_bodyid[c.geom2]
            if b1 in hand:
                held.add(self._body_label(b2))
            if b2 in hand:
                held.add(self._body_label(b1))
        return held

    def _update_contacts(self) -> None:
        d, m = self.data, self.sm.model
        now = set()
        for c in d.contact[:d.ncon]:
            a, b = sorted((self._body_label(m.geom_bodyid[c.geom1]), self._body_label(m.geom_bodyid[c.geom2])))
            if a != b and (a in self.sm.part_bodies or b in self.sm.part_bodies):
                now.add((a, b))
        with self._events_lock:
            for kind, pairs in (("begin", now - self._contacts), ("end", self._contacts - now)):
                for a, b in sorted(pairs):
                    self._contact_events.append({"kind": kind, "a": a, "b": b, "t_s": float(d.time)})
            del self._contact_events[:-1000]      # nobody listening: keep memory bounded
        self._contacts = now

    # ---- the loop --------------------------------------------------------------------------------------------
    def _busy(self) -> bool:
        if self._traj is not None or self._halt.active:
            return True
        if any(g.state != g.target for g in self._grippers.values()):
            return True
        return not self._parts_at_rest()

    def _parts_at_rest(self) -> bool:
        v = np.array([np.linalg.norm(self.data.qvel[dof:dof + 3]) for dof in self.sm.part_dof.values()])
        return not bool(np.any(v > PART_REST_M_S))

    def _at_rest_for_the_next_command(self) -> bool:
        """As fast as possible, a motion ends only once the parts are at rest too: the world then pauses, and the next
        command lands on the same step however long the executor takes (the physics is deterministic)."""
        return self.time_factor > 0 or self._parts_at_rest()

    def _loop(self) -> None:
        dt = self.sm.model.opt.timestep
        wall0, sim0 = time.perf_counter(), 0.0
        while self._running.is_set():
            t = time.perf_counter()
            stepped, busy = self._chunk(dt)
            if not stepped:        # as fast as possible and nothing moves: the world waits for the next command
                wall0, sim0 = time.perf_counter(), 0.0
                time.sleep(IDLE_POLL_S)
                continue
            elapsed = time.perf_counter() - t
            if busy:
                self.wall_busy_s += elapsed
                self.sim_busy_s += stepped * dt
            factor = self.time_factor
            if factor > 0:
                sim0 += stepped * dt
                delay = wall0 + sim0 / factor - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.1:
                    wall0, sim0 = time.perf_counter(), 0.0       # fell behind: don't burst to catch up
            else:
                wall0, sim0 = time.perf_counter(), 0.0
                time.sleep(YIELD_S)             # sleep(0) keeps the GIL from zenoh's callbacks: really yield

    def _chunk(self, dt: float) -> tuple[int, bool]:
        """CHUNK_STEPS steps under the physics lock, so commands come in between chunks only (as fast as
        possible, the world pauses at a chunk boundary, the same one for the same commands), or none when
        everything is at rest and time runs as fast as possible. Returns (steps made, whether something moved)."""
        with self._lock:
            busy = self._busy()
            if not busy and self.time_factor == 0:
                return 0, False
            steps = 0
            while steps < CHUNK_STEPS:
                self._step(dt)
                steps += 1
                slow = self._faults.slow_step_s
                if slow:              # fault: a step this slow (a costly model, a starved CPU)
                    time.sleep(slow)
                if self._ends_due or self._snap_due:
                    ended = bool(self._ends_due)
                    self._publish_step()
                    if ended and self.time_factor == 0:
                        break         # as fast as possible, the world pauses on the step a motion ended
            self._update_contacts()
            self._publish_step()
        return steps, busy

    def _publish_step(self) -> None:
        """Snapshot the world, then let the end notices of the steps since out (under the physics lock)."""
        self._snapshot()
        self._snap_due = False
        ends, self._ends_due = self._ends_due, []
        for kind, message in ends:
            super()._notify_end(kind, message)

    def _notify_end(self, kind: str, message: str = "") -> None:
        self._ends_due.append((kind, message))      # out with the snapshot of the step that ended it

    def _set_ctrl(self) -> None:
        d, sm = self.data, self.sm
        d.ctrl[sm.act_pos] = self._ref[0]
        d.ctrl[sm.act_vel] = self._ref[1]
        for arm, g in self._grippers.items():
            half = self._openings[arm] / 2 if g.target == "open" else -0.01    # closing pushes at the force limit
            d.ctrl[sm.finger_acts[arm]] = half

    def _step(self, dt: float) -> None:
        if self._traj is not None:
            self._advance(dt)
        elif self._halt.active:
            self._ref, end = self._halt.advance(dt)
            if end is not None:
                self._notify_end(*end)
        self._set_ctrl()
        mujoco.mj_step(self.sm.model, self.data)
        self._update_grippers()

    def _advance(self, dt: float) -> None:
        traj = self._traj
        self._t += dt
        self._ref = list(sample(traj, self._t))
        if self._t < traj.duration_s:
            return
        self._ref[1][:], self._ref[2][:] = 0.0, 0.0
        self._settle_t += dt
        d, sm = self.data, self.sm
        err = np.abs(d.qpos[sm.qpos_adr] - self._ref[0])
        speed = np.abs(d.qvel[sm.dof_adr])
        joints = bool(np.all(err < SETTLE_RAD) and np.all(speed < SETTLE_RAD_S))
        settled = joints and self._at_rest_for_the_next_command()
        if settled or self._settle_t >= MAX_SETTLE_S:
            self._traj = None
            how = ("settled" if settled else f"joints settled, a part still moving after {MAX_SETTLE_S} s" if joints
                   else f"not settled after {MAX_SETTLE_S} s (max error {err.max():.4f} rad)")
            self._notify_end("done", f"reached the last sample after {traj.duration_s:.3f} s, {how}")

    def _update_grippers(self) -> None:
        d, sm = self.data, self.sm
        for arm, g in self._grippers.items():
            if g.state == g.target:
                continue
            adr = sm.finger_joints[arm]
            slow = bool(np.all(np.abs(d.qvel[sm.finger_dofs[arm]]) < FINGER_REST_M_S))
            elapsed = d.time - g.since_s
            late = elapsed > 3 * self.world.gripper.close_time_s
            if g.target == "open":
                at = bool(np.all(np.abs(d.qpos[adr] - self._openings[arm] / 2) < 5e-4))
                done = (at and slow and self._at_rest_for_the_next_command()) or late
            else:
                done = (slow and elapsed > 0.05 and self._at_rest_for_the_next_command()) or late
            if done:
                g.state = g.target
                self._snap_due = True
