"""A simulated Nextage: integrates commanded trajectories in (scaled) real time, with lag, gripper timing and faults."""

from __future__ import annotations

import logging
import math
import os
import time

import numpy as np

from drivers.backends.base import Backend, BackendState, SafeStop, gripper_command, initial_positions
from drivers.backends.faults import FaultSwitches
from drivers.base import GripperCommand, Hand, JointTrajectory
from drivers.errors import DriverError
from drivers.limits import RobotLimits
from drivers.messages import FaultMsg
from drivers.motion import sample

log = logging.getLogger(__name__)
DIE_EXIT_CODE = 17                    # exit status of a bridge killed by the die_at_fraction fault
MAX_STEP_FACTOR = 5                   # one integration step covers at most this many nominal steps
FD_STEP_S = 1e-3                      # sim s: the finite difference that gives the commanded path's speed
STALL_S = 1.0                         # frozen this long (the clients' lease): the trajectory is orphaned, stop it


class MockBackend(FaultSwitches, Backend):
    """Simulated robot; sim time runs time_factor x wall time; tracking lag is first order with lag_tau_s (sim s)."""

    robot_words = "the mock robot"

    def __init__(self, limits: RobotLimits, initial_q: np.ndarray | None = None, time_factor: float = 1.0,
                 lag_tau_s: float = 0.0, gripper_open_s: float = 0.5, gripper_close_s: float = 0.5,
                 step_s: float = 0.002,
                 faults: FaultMsg | None = None, parts=None) -> None:
        super().__init__(limits)
        self.parts = parts                 # a KinematicParts, or None: no parts (and no nudge fault)
        self._traj_count, self._nudge_at = 0, -1
        if time_factor <= 0 or lag_tau_s < 0 or min(gripper_open_s, gripper_close_s) < 0 or step_s <= 0:
            raise DriverError(f"mock: time_factor {time_factor} must be > 0, lag_tau_s {lag_tau_s}, gripper_open_s "
                              f"{gripper_open_s} and gripper_close_s {gripper_close_s} >= 0, step_s {step_s} > 0")
        j = len(limits.names)
        q0, outside = initial_positions(limits, initial_q, "mock")
        if outside:       # a real robot can be there too; only recovery moves back inside are admitted
            log.warning("mock starts outside the position limits of %s", outside)
        self.time_factor, self.lag_tau_s, self.step_s = time_factor, lag_tau_s, step_s
        self.gripper_open_s, self.gripper_close_s = gripper_open_s, gripper_close_s    # sim seconds
        self._ref = [q0.copy(), np.zeros(j), np.zeros(j)]       # commanded q, v, a
        self._q, self._v = q0.copy(), np.zeros(j)               # "measured" (after the lag)
        self._ref_v = np.zeros(j)                               # the reference's real rate of change
        self._traj: JointTrajectory | None = None
        self._t = 0.0
        self._halt = SafeStop(limits)
        self._grippers = {"left": "open", "right": "open"}
        self._gripper_until: dict[str, float] = {}
        self._init_faults()
        if faults is not None:
            self.set_faults(faults)

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def open(self) -> None:
        if self._thread is None:
            self._start_loop(self._loop, "mock-robot")

    def close(self) -> None:
        self._stop_loop(1.0)

    # ---- fault switches (test-only) --------------------------------------------------------------------------
    def check_faults(self, msg: FaultMsg) -> None:
        sim_only = [k for k in ("friction", "topple", "slow_step_s") if getattr(msg, k) is not None]
        if msg.nudge is not None and self.parts is None:
            sim_only.append("nudge (the mock has parts only with --sim-world)")
        if sim_only:
            raise DriverError(f"fault switches {sim_only} need parts and physics: use --backend sim")
        if msg.nudge is not None and msg.nudge.part not in self.parts.poses:
            raise DriverError(f"nudge part {msg.nudge.part!r} is unknown; valid: {sorted(self.parts.poses)}")
        if msg.joint_fault is not None and msg.joint_fault.joint not in self.names:
            raise DriverError(f"joint_fault joint {msg.joint_fault.joint!r} is unknown; valid: {list(self.names)}")

    def faults_changed(self, msg: FaultMsg) -> None:
        if msg.nudge is not None:
            self._nudge_at = self._traj_count + msg.nudge.at_trajectory

    # ---- commands ---------------------------------------------------------------------------------------------
    def state(self) -> BackendState:
        with self._lock:
            return BackendState(self._q.copy(), self._v.copy(), self._ref[2].copy(), dict(self._grippers),
                                time.time_ns())

    def start(self, traj: JointTrajectory) -> None:
        with self._lock:
            if self._traj is not None or self._halt.active:
                raise DriverError("mock: a trajectory is already running; stop it first")
            if traj.joint_names != self.names:
                raise DriverError(f"mock: trajectory joints {traj.joint_names} must be all joints {self.names} "
                                  "in order")
            self._traj, self._t = traj, 0.0
            nudge = self._faults.nudge
            if nudge is not None and self._traj_count == self._nudge_at:
                self.parts.nudge(nudge.part, nudge.xyz_m, nudge.yaw_deg)
                self._faults = self._faults.model_copy(update={"nudge": None})
                log.warning("fault injection: part %s nudged by %s m", nudge.part, nudge.xyz_m)
            self._traj_count += 1

    # ---- the parts (with --sim-world): what the sim-only keys report -------------------------------------------
    @property
    def has_parts(self) -> bool:
        """True when the mock carries kinematic parts."""
        return self.parts is not None

    def part_poses(self) -> dict[str, np.ndarray]:
        """X_WP of every part (4x4, W)."""
        with self._lock:
            return {n: X.copy() for n, X in self.parts.poses.items()}

    @property
    def sim_time_s(self) -> float:
        return self._t_sim_now()

    sim_busy_s = wall_busy_s = 0.0

    def take_contact_events(self) -> list[dict]:
        """The mock computes no contacts."""
        return []

    def progress_s(self) -> float:
        with self._lock:
            return self._t

    def stop(self, reason: str) -> float:
        with self._lock:
            return self._begin_stop("stopped", reason)

    def _begin_stop(self, kind: str, reason: str) -> float:
        # from how the reference really moves (its rate of change), not the velocity the trajectory claims
        took = self._halt.begin(self._traj is not None, self._ref, lambda: self._ref_v, kind, reason)
        self._traj = None
        return took

    def gripper(self, hand: Hand, command: GripperCommand, timeout_s: float, opening_m: float | None = None) -> str:
        hand, command = gripper_command(hand, command)
        arm = hand.value
        target = "open" if command is GripperCommand.OPEN else "closed"
        with self._lock:
            if self._grippers[arm] == target:
                return target
            self._grippers[arm] = "opening" if command is GripperCommand.OPEN else "closing"
            took = self.gripper_open_s if command is GripperCommand.OPEN else self.gripper_close_s
            self._gripper_until[arm] = self._t_sim_now() + took
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._grippers[arm] == target:
                    return target
            time.sleep(0.002)
        raise DriverError(f"gripper {arm} did not reach {target} within {timeout_s} s")

    # ---- simulation loop -------------------------------------------------------------------------------------
    def _t_sim_now(self) -> float:
        return time.monotonic() * self.time_factor

    def _loop(self) -> None:
        last = time.monotonic()
        while self._running.is_set():
            time.sleep(self.step_s)
            now = time.monotonic()
            gap = now - last
            last = now
            if gap > STALL_S:
                self._stalled(gap)
            # never integrate a long gap in one go: the reference would jump
            self._step(min(gap, MAX_STEP_FACTOR * self.step_s) * self.time_factor)

    def _stalled(self, gap_s: float) -> None:
        """The process was frozen for gap_s: the trajectory's timing is lost, so stop it from where it is."""
        with self._lock:
            if self._traj is not None:
                log.warning("mock was frozen for %.2f s: safe stop of the running trajectory", gap_s)
                self._begin_stop("stopped", f"the robot controller was frozen for {gap_s:.2f} s; safe stop")

    def _step(self, dt: float) -> None:
        with self._lock:
            if self._traj is not None:
                self._advance_trajectory(dt)
            elif self._halt.active:
                self._ref, end = self._halt.advance(dt)
                self._ref_v = self._ref[1].copy()               # our own ruckig profile: its velocity is real
                if end is not None:
                    self._notify_end(*end)
            else:
                self._ref[1][:], self._ref[2][:] = 0.0, 0.0
                self._ref_v = np.zeros_like(self._ref_v)
            q_prev = self._q.copy()
            if self.lag_tau_s > 0:
                self._q += (self._ref[0] - self._q) * (1.0 - math.exp(-dt / self.lag_tau_s))
            else:
                self._q = self._ref[0].copy()
            # the reported velocity is the measured motion, whatever the trajectory claimed
            if self.lag_tau_s > 0:
                self._v = (self._q - q_prev) / dt if dt > 0 else self._v
            else:
                self._v = self._ref_v.copy()
            t_sim = self._t_sim_now()
            for arm, until in list(self._gripper_until.items()):
                if t_sim >= until:
                    self._grippers[arm] = "open" if self._grippers[arm] == "opening" else "closed"
                    del self._gripper_until[arm]
                    if self.parts is not None:
                        if self._grippers[arm] == "closed":
                            self.parts.grip(arm, self._q)
                        else:
                            self.parts.release(arm)
            if self.parts is not None and self.parts.held:
                self.parts.follow(self._q)

    def _advance_trajectory(self, dt: float) -> None:
        traj = self._traj
        self._t += dt
        frac = self._t / max(traj.duration_s, 1e-9)
        if self._faults.die_at_fraction is not None and frac >= self._faults.die_at_fraction:
            log.error("fault injection: the mock robot dies at %.0f %% of the trajectory", 100 * frac)
            os._exit(DIE_EXIT_CODE)       # a crash, not a shutdown: no cleanup, sockets just close
        jf = self._faults.joint_fault
        if jf is not None and frac >= jf.at_fraction:
            self._faults = self._faults.model_copy(update={"joint_fault": None})
            self._ref = list(sample(traj, self._t))
            self._ref_v = (self._ref[0] - sample(traj, self._t - FD_STEP_S)[0]) / FD_STEP_S
            self._begin_stop("fault", f"joint {jf.joint}: simulated servo fault at t={self._t:.3f} s; safe stop")
            return
        self._ref = list(sample(traj, self._t))
        # the commanded path's own rate of change now (positions only, not the velocities it claims)
        self._ref_v = (self._ref[0] - sample(traj, self._t - FD_STEP_S)[0]) / FD_STEP_S
        if self._t >= traj.duration_s:
            self._traj = None
            self._ref[1][:], self._ref[2][:] = 0.0, 0.0
            self._ref_v = np.zeros_like(self._ref_v)
            self._notify_end("done", f"reached the last sample after {traj.duration_s:.3f} s")
