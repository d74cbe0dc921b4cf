"""The robot-side bridge process: serves the zenoh robot protocol for one backend (mock, sim or Nextage)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError

from drivers import messages as m
from drivers.admission import AdmissionWorker
from drivers.backends.base import Backend, joint_positions
from drivers.backends.configs import MockConfig, NextageConfig, SimConfig, make_backend, parse_backend_config
from drivers.backends.faults import FaultSwitches
from drivers.base import GripperCommand, Hand, JointTrajectory
from drivers.errors import DriverError
from drivers.keys import RobotKeys
from drivers.limits import CONTROLLER_ORDER, RobotLimits
from drivers.motion import expand, plan_stop
from drivers.validation import Tolerances
from drivers.zenoh_config import DEFAULT_LEASE_MS, open_session, session_config, teardown

log = logging.getLogger(__name__)
JSON = zenoh.Encoding.APPLICATION_JSON
PARENT_POLL_S = 0.2               # how often the bridge checks that its parent process lives
GRIPPER_REST_RAD_S = 0.02          # joint speeds below this count as at rest for a gripper command
QUEUE_COMMAND = 4                  # queries waiting per command key (trajectory, gripper, ...); older ones are dropped
QUEUE_STOP = 16                    # stop queries waiting; any one of them stops the robot


@dataclass
class BridgeConfig:
    """Where the bridge listens and how often it publishes; zenoh_config_file is merged onto the loopback defaults."""

    cell_id: str
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    zenoh_config_file: str | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    state_rate_hz: float = 200.0
    progress_rate_hz: float = 10.0
    enable_fault_key: bool = False          # test-only robot/fault queryable
    tolerances: Tolerances = field(default_factory=Tolerances)


@dataclass
class _Active:
    id: str
    client_token: str | None
    duration_s: float
    started: bool = False          # False while the (slow) controller has not been given it yet: stop cancels it
    message: str = ""              # why it was cancelled before it started


class Bridge:
    """Validates and executes trajectories on a backend, publishes state/events, stops safely when told or orphaned."""

    def __init__(self, config: BridgeConfig, limits: RobotLimits, backend: Backend) -> None:
        if backend.names != limits.names:
            raise DriverError(f"backend joints {backend.names} differ from limits joints {limits.names}")
        self.config, self.limits, self.backend = config, limits, backend
        self._faults = backend if isinstance(backend, FaultSwitches) else None   # test backends only
        self.keys = RobotKeys(config.cell_id)
        self._lock = threading.RLock()
        self._admission = threading.Semaphore(1)      # one trajectory request checked at a time
        self._checker = AdmissionWorker(limits, config.tolerances)
        self._gripper_busy = threading.Lock()         # gripper commands run one at a time
        self._active: _Active | None = None
        self._alive_clients: set[str] = set()
        self._running = threading.Event()
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._state_pub = self._event_pub = None      # declared by start(), with the rest of the protocol
        self._sim_pubs = None
        self._thread: threading.Thread | None = None

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the backend and the zenoh session, declare the protocol, start publishing."""
        cfg = self.config
        try:
            conf = session_config(cfg.listen, cfg.connect, cfg.lease_ms, cfg.zenoh_config_file)
            self._declare(conf, loopback=cfg.zenoh_config_file is None)
        except BaseException as exc:
            self.close()          # __exit__ does not run when __enter__ raises: release what was opened
            if isinstance(exc, Exception) and not isinstance(exc, DriverError):
                raise DriverError(f"bridge for cell {cfg.cell_id} could not start: {exc}") from exc
            raise
        log.info("bridge for cell %s up on %s", cfg.cell_id, cfg.listen or cfg.zenoh_config_file)

    def _declare(self, conf: zenoh.Config, loopback: bool) -> None:
        # the session first: a taken port fails before we connect to the robot
        self._session = s = open_session(conf, require_loopback=loopback)
        self._checker.open()
        self.backend.open()
        self._warm_stop_path()
        k = self.keys
        self._state_pub = s.declare_publisher(k.state)
        self._event_pub = s.declare_publisher(k.events)
        self._entities = [
            self._state_pub, self._event_pub,
            self._queue(k.trajectory, self._on_trajectory),
            self._queue(k.gripper, self._on_gripper),
            self._queue(k.stop, self._on_stop, QUEUE_STOP),
            s.liveliness().declare_subscriber(k.clients, self._on_client_liveliness, history=True),
        ]
        if self.config.enable_fault_key:
            self._entities.append(self._queue(k.fault, self._on_fault))
        self._sim_pubs = None
        if self.backend.has_parts:                     # sim (or a mock with parts): the sim-only keys
            self._sim_pubs = (s.declare_publisher(k.sim_parts), s.declare_publisher(k.sim_contacts))
            self._entities += [*self._sim_pubs, self._queue(k.sim_parts, self._on_sim_parts)]
        self._running.set()
        self._thread = threading.Thread(target=self._loop, name="bridge-publish", daemon=True)
        self._thread.start()
        self.backend.activate()
        # the token last: once clients see it, every queryable is already there
        self._entities.append(s.liveliness().declare_token(k.alive))

    def _warm_stop_path(self) -> None:
        """Do the stop path's first-call work (ruckig's stop planner, the stop messages) before serving, so the
        first stop after a start is answered as fast as the later ones."""
        lim = self.limits
        mid = (lim.lower + lim.upper) / 2
        q = np.where(np.isfinite(mid), mid, 0.0)          # a joint without limits: anywhere
        plan_stop(q, 0.1 * lim.velocity, np.zeros_like(q), lim.velocity, lim.acceleration, lim.jerk, lim.lower,
                  lim.upper)
        m.decode(m.StopMsg, m.encode(m.StopMsg(reason="warm-up")))
        m.encode(m.StopReply(ok=True, stopped_id="warm-up", stop_duration_s=0.0, message="warm-up"))

    def _queue(self, key: str, handle, capacity: int = QUEUE_COMMAND) -> zenoh.Queryable:
        """A queryable whose queries wait in a ring of `capacity` (the oldest is dropped when full, and its asker
        gets no reply) for a thread of its own that runs handle(query).

        zenoh's network threads only push into the ring, so they never wait for us: a flood or a slow check on one
        key cannot hold back another key's queries (with a plain callback, a full callback queue blocks the
        network thread, and with it every other query that arrives on that thread).
        """
        queryable = self._session.declare_queryable(key, zenoh.handlers.RingChannel(capacity))
        ring = queryable.handler

        def serve() -> None:
            while True:
                try:
                    query = ring.recv()
                except Exception:  # zenoh's ZError: the queryable was undeclared, the ring is closed
                    return
                try:
                    handle(query)
                except Exception:  # the thread must survive a bad query; the error is logged
                    log.exception("handling a query for %s failed", key)
                del query          # answered (a worker holds it if it still needs it): zenoh ends the query now

        threading.Thread(target=serve, name=f"bridge-{key.rsplit('/', 1)[-1]}", daemon=True).start()
        return queryable

    def close(self) -> None:
        """Stop any motion, undeclare everything, close the session and the backend; safe after a failed start."""
        self.backend.deactivate()                     # no command starts from here on
        self._running.clear()
        with self._lock:
            self._cancel_pending("bridge shutting down")
        try:
            self.backend.stop("bridge shutting down")
        except DriverError as exc:
            log.warning("stop at shutdown failed: %s", exc)
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        teardown(self._session, self._entities)   # bounded: a frozen peer would hold zenoh's close for 10 s
        self._entities, self._session = [], None
        self._checker.close()
        self.backend.close()

    def __enter__(self) -> "Bridge":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- publishing loop -------------------------------------------------------------------------------------
    def _event(self, kind: str, traj_id: str | None, t_s: float = 0.0, duration_s: float = 0.0,
               message: str = "") -> None:
        ev = m.EventMsg(kind=kind, id=traj_id, t_s=t_s, duration_s=duration_s, message=message, stamp_ns=time.time_ns())
        self._event_pub.put(m.encode(ev), encoding=JSON)

    def _loop(self) -> None:
        period = 1.0 / self.config.state_rate_hz
        progress_every = max(1, round(self.config.state_rate_hz / self.config.progress_rate_hz))
        next_t, tick = time.perf_counter(), 0
        while self._running.is_set():
            next_t += period
            tick += 1
            try:
                self._publish_once(tick % progress_every == 0)
            except Exception:  # the loop must survive a bad tick; the error is logged, not swallowed silently
                log.exception("bridge publish tick failed")
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.perf_counter()        # fell behind: don't burst to catch up

    def _publish_once(self, with_progress: bool) -> None:
        with self._lock:
            active = self._active
            end = self.backend.take_end()
            if active is not None and not active.started:
                active = None        # not given to the robot yet: no progress, and an end notice cannot be its
            elif end is not None:
                self._active = None
        st = self.backend.state()
        if self.backend.feedback_ok:
            msg = m.JointStateMsg(stamp_ns=st.stamp_ns, names=list(self.limits.names), positions=st.q.tolist(),
                                  velocities=st.v.tolist(), grippers=st.grippers,
                                  executing=None if end is not None or active is None else active.id)
            self._state_pub.put(m.encode(msg), encoding=JSON)
        if self._sim_pubs is not None:
            self._publish_sim(with_progress)
        if active is None:
            return
        if end is not None:
            self._event(end.kind, active.id, self.backend.progress_s(), active.duration_s, end.message)
        elif with_progress:
            self._event("progress", active.id, self.backend.progress_s(), active.duration_s)

    def _sim_parts_msg(self) -> m.SimPartsMsg:
        poses = self.backend.part_poses()
        return m.SimPartsMsg(stamp_ns=time.time_ns(), sim_time_s=self.backend.sim_time_s,
                             poses={n: X.tolist() for n, X in poses.items()}, busy_sim_s=self.backend.sim_busy_s,
                             busy_wall_s=self.backend.wall_busy_s)

    def _publish_sim(self, with_parts: bool) -> None:
        parts_pub, contacts_pub = self._sim_pubs
        for ev in self.backend.take_contact_events():
            contacts_pub.put(m.encode(m.SimContactMsg(**ev, stamp_ns=time.time_ns())), encoding=JSON)
        if with_parts:
            parts_pub.put(m.encode(self._sim_parts_msg()), encoding=JSON)

    def _on_sim_parts(self, query: zenoh.Query) -> None:
        self._reply(query, self._sim_parts_msg(), self.keys.sim_parts)

    # ---- queries ---------------------------------------------------------------------------------------------
    def _reply(self, query: zenoh.Query, msg: BaseModel, key: str) -> None:
        query.reply(key, m.encode(msg), encoding=JSON)        # a reply travels at its query's priority

    def _command_payload(self, query: zenoh.Query, key: str, max_bytes: int = m.MAX_SMALL_PAYLOAD_BYTES
                         ) -> tuple[bytes | None, str]:
        """The payload of a command query, or None with the reason it must not act (wrong key, none, too big)."""
        if str(query.key_expr) != key:
            return None, (f"commands act only on a query for exactly {key} (this one was for {query.key_expr}); "
                          "see docs/protocol.md")
        if query.payload is None or len(query.payload) == 0:
            return None, f"{key} needs a JSON command payload (see docs/protocol.md)"
        size = len(query.payload)
        if size > max_bytes:
            return None, f"payload of {size} bytes is over the limit of {max_bytes} bytes for {key}"
        return query.payload.to_bytes(), ""

    def _on_trajectory(self, query: zenoh.Query) -> None:
        key = self.keys.trajectory
        payload, why = self._command_payload(query, key, m.MAX_PAYLOAD_BYTES)
        if payload is None:
            self._answer(query, lambda: self._reject(None, [m.Violation(kind="not_a_command", message=why)], why))
            return
        if not self._admission.acquire(blocking=False):
            text = "busy: another trajectory request is being checked; send one at a time"
            self._answer(query, lambda: self._reject(None, [m.Violation(kind="busy", message=text)], text))
            return

        # parsing and checking a large message takes time: never on zenoh's callback thread, never under _lock
        def work() -> None:
            try:
                admitted = self._answer(query, lambda: self._admit(payload))
            finally:
                self._admission.release()
            if admitted is not None:
                if self._faults is not None:
                    time.sleep(self._faults.command_delay_s)     # fault injection: a slow controller
                self._answer(query, lambda: self._launch(*admitted))
            query.drop()

        threading.Thread(target=work, name="bridge-admit", daemon=True).start()

    def _answer(self, query: zenoh.Query, make):
        """Reply with make()'s TrajectoryReply, or return its (active, trajectory) to launch (no reply yet)."""
        try:
            out = make()
        except Exception as exc:  # never leave a query without an answer
            log.exception("trajectory handler failed")
            out = m.TrajectoryReply(status="rejected", message=f"bridge error: {exc}")
        if not isinstance(out, m.TrajectoryReply):
            return out
        try:
            self._reply(query, out, self.keys.trajectory)
        except Exception as exc:  # the session may be closing under a late worker
            log.warning("trajectory reply not sent: %s", exc)
        return None

    def _reject(self, traj_id: str | None, violations: list[m.Violation], message: str,
                client: str | None = None) -> m.TrajectoryReply:
        log.info("rejected trajectory %s from %s: %s%s", traj_id, client or "unknown client", message,
                 "".join(f"; {v.message}" for v in violations[:3]))
        listed = violations[:m.MAX_VIOLATIONS]
        if len(violations) > len(listed):
            message += f" (the first {len(listed)} of {len(violations)} are listed)"
        return m.TrajectoryReply(id=traj_id, status="rejected", violations=listed, message=message)

    def _busy(self) -> str | None:
        active = self._active
        if active is None:
            return None
        return f"busy: trajectory {active.id} is running; stop it or wait for its end event"

    def _admit(self, payload: bytes) -> m.TrajectoryReply | tuple[_Active, JointTrajectory]:
        """Validate a trajectory query: a rejection, or the admitted (active, trajectory over all joints)."""
        with self._lock:
            busy = self._busy()
        # the robot is idle, so its state holds still while the worker process parses and checks the message
        st = self.backend.state()
        head, violations, checked = self._checker.check(payload, st.q, st.v)
        traj_id, who = head.get("id"), head.get("client_token")
        if "schema_errors" in head:
            return self._reject(None, violations, f"malformed trajectory message: {head['schema_errors']} problems")
        if not self.backend.active:
            text = "the robot backend is inactive: commands are refused (its state is still published)"
            return self._reject(traj_id, [m.Violation(kind="inactive", message=text)], text, who)
        refusal = None if self._faults is None else self._faults.consume_rejection()
        if refusal:
            return self._reject(traj_id, [m.Violation(kind="robot_refused", message=refusal)], refusal, who)
        if busy:
            return self._reject(traj_id, [m.Violation(kind="busy", message=busy)], busy, who)
        violations += self._token_violations(who)
        if violations:
            return self._reject(traj_id, violations, f"{len(violations)} violations", who)
        traj = expand(checked, self.limits.names, st.q)
        with self._lock:
            busy = self._busy()
            moved = np.abs(self.backend.state().q - st.q).max()
            if busy or moved > self.config.tolerances.start_position_rad:
                text = busy or f"the robot moved {moved:.4f} rad while the trajectory was checked; send it again"
                return self._reject(traj_id, [m.Violation(kind="busy", message=text)], text, who)
            # registered before it starts: from here on it is "the" trajectory (busy for others, stop cancels it)
            active = self._active = _Active(traj_id, who, traj.duration_s)
        return active, traj

    def _launch(self, active: _Active, traj: JointTrajectory) -> m.TrajectoryReply:
        """Give an admitted trajectory to the robot, unless a stop cancelled it meanwhile."""
        with self._lock:
            if self._active is not active:
                text = f"stopped before it started ({active.message})"
                return self._reject(active.id, [m.Violation(kind="stopped_before_start", message=text)], text)
            try:
                self.backend.start(traj)
            except BaseException:
                self._active = None
                raise
            active.started = True
        self._event("accepted", active.id, 0.0, traj.duration_s)
        log.info("admitted trajectory %s from %s: %.3f s, %d samples", active.id,
                 active.client_token or "unknown client", traj.duration_s, len(traj.times_s))
        return m.TrajectoryReply(id=active.id, status="accepted", duration_s=traj.duration_s)

    def _token_violations(self, token: str | None) -> list[m.Violation]:
        """Why a client_token cannot be watched: outside robot/clients/* (nobody subscribes there) or not alive."""
        if token is None:
            return []
        if not self.keys.is_client(token):
            return [m.Violation(kind="client_token_outside_clients", message=(
                f"client_token {token!r} is not a key {self.keys.clients[:-1]}<client_id> (client_id: letters, "
                "digits, '_', '-'); the bridge watches only those tokens, so it could not stop if yours vanished"))]
        if not self._client_alive(token):
            return [m.Violation(kind="client_not_alive", message=(
                f"client_token {token!r} is not a live liveliness token; declare it before sending, "
                "or omit client_token"))]
        return []

    def _cancel_pending(self, reason: str) -> str | None:
        """Under _lock: drop a trajectory not yet started and publish its `stopped` end; its id, or None."""
        active = self._active
        if active is None or active.started:
            return None
        active.message = reason
        self._active = None
        self._event("stopped", active.id, 0.0, active.duration_s, f"stopped before it started: {reason}")
        return active.id

    def _client_alive(self, token: str) -> bool:
        if token in self._alive_clients:
            return True
        # the token may be younger than our subscriber's last update: ask once, briefly
        replies = self._session.liveliness().get(token, timeout=0.2)
        return any(r.ok is not None and str(r.ok.key_expr) == token for r in replies)

    def _on_client_liveliness(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self._alive_clients.add(key)
            return
        self._alive_clients.discard(key)
        with self._lock:
            active = self._active
            if active is None or active.client_token != key:
                return
            log.warning("commanding client %s disappeared during %s: safe stop", key, active.id)
            reason = f"commanding client {key} disappeared"
            if self._cancel_pending(reason) is None:
                self.backend.stop(reason)

    def _on_stop(self, query: zenoh.Query) -> None:
        key = self.keys.stop
        try:
            raw, why = self._command_payload(query, key)
            if raw is None:
                log.info("ignored stop query: %s", why)
                self._reply(query, m.StopReply(ok=False, message=why), key)
                return
            msg = m.decode(m.StopMsg, raw)
            reason = msg.reason or "stop requested"
            with self._lock:
                active = self._active
                if self._cancel_pending(reason) is not None:
                    text, duration = "cancelled before it started: the robot did not move", 0.0
                else:
                    duration = self.backend.stop(reason) if active else 0.0
                    text = "stopping" if active else "idle: nothing to stop"
            log.info("stop (%s): %s%s", reason, text, f" trajectory {active.id}" if active else "")
            reply = m.StopReply(ok=True, stopped_id=active.id if active else None, stop_duration_s=duration,
                                message=text)
        except DriverError as exc:
            reply = m.StopReply(ok=False, message=str(exc))
        self._reply(query, reply, key)

    def _on_gripper(self, query: zenoh.Query) -> None:
        key = self.keys.gripper
        raw, why = self._command_payload(query, key)
        try:
            if raw is None:
                raise DriverError(why)
            msg = m.decode(m.GripperMsg, raw)
            self._gripper_allowed(msg)
        except DriverError as exc:
            log.info("refused gripper command: %s", exc)
            self._reply(query, m.GripperReply(ok=False, message=str(exc)), key)
            return
        if not self._gripper_busy.acquire(blocking=False):
            self._reply(query, m.GripperReply(ok=False, arm=msg.arm, message=(
                "busy: another gripper command is running; send one at a time")), key)
            return

        # the gripper takes time: answer from a worker so zenoh's callback thread stays free (stop must get through)
        def work() -> None:
            try:
                state = self.backend.gripper(Hand(msg.arm), GripperCommand(msg.command), timeout_s=10.0,
                                             opening_m=msg.opening_m)
                reply = m.GripperReply(ok=True, arm=msg.arm, state=state, message=f"{msg.arm} gripper {state}")
                log.info("gripper %s %s from %s: %s", msg.arm, msg.command, msg.client_token or "unknown client", state)
            except DriverError as exc:
                reply = m.GripperReply(ok=False, arm=msg.arm, message=str(exc))
            finally:
                self._gripper_busy.release()
            try:
                self._reply(query, reply, key)
            except Exception as exc:  # the session may be closing under a late worker
                log.warning("gripper reply not sent: %s", exc)
            query.drop()

        threading.Thread(target=work, name="bridge-gripper", daemon=True).start()

    def _gripper_allowed(self, msg: m.GripperMsg) -> None:
        """Raise DriverError unless this gripper command may run now (active, who commands it, is an arm moving)."""
        self.backend.require_active(f"gripper {msg.arm} {msg.command}")
        with self._lock:
            active = self._active
        if active is not None:
            if active.client_token is None or msg.client_token != active.client_token:
                raise DriverError(f"trajectory {active.id} is running: only its owner (client_token "
                                  f"{active.client_token}) may command the grippers until it ends")
            if not msg.while_moving:
                raise DriverError(f"trajectory {active.id} is running: a gripper command during a motion needs "
                                  "while_moving: true (the plan says so)")
            return
        speed = float(np.abs(self.backend.state().v).max())
        if speed > GRIPPER_REST_RAD_S and not msg.while_moving:
            raise DriverError(f"the robot still moves ({speed:.3f} rad/s): gripper commands wait until it is at rest "
                              f"(<= {GRIPPER_REST_RAD_S} rad/s) unless while_moving: true")

    def _on_fault(self, query: zenoh.Query) -> None:
        key = self.keys.fault
        try:
            raw, why = self._command_payload(query, key)
            if raw is None:
                raise DriverError(why)
            msg = m.decode(m.FaultMsg, raw)
            if self._faults is None:
                raise DriverError(f"backend {type(self.backend).__name__} has no fault switches (mock and sim only)")
            reply = m.FaultReply(ok=True, active=self._faults.set_faults(msg))
        except DriverError as exc:
            reply = m.FaultReply(ok=False, message=str(exc))
        self._reply(query, reply, key)


# ---- process entry -----------------------------------------------------------------------------------------------
def parse_fault(text: str) -> m.FaultMsg:
    """--fault value: drop_state | reject_next | delay=S | die_at=F | joint=NAME@F | friction=MU (sim) |
    nudge=PART@DX,DY[@K] (sim: m, at the K-th next trajectory) | topple=PART (sim) | slow_step=S (sim)."""
    key, _, val = text.partition("=")
    try:
        if key == "drop_state":
            return m.FaultMsg(drop_state=True)
        if key == "reject_next":
            return m.FaultMsg(reject_next=True)
        if key == "delay":
            return m.FaultMsg(delay_s=float(val))
        if key == "die_at":
            return m.FaultMsg(die_at_fraction=float(val))
        if key == "joint":
            name, _, frac = val.partition("@")
            return m.FaultMsg(joint_fault=m.JointFaultSpec(joint=name, at_fraction=float(frac)))
        if key == "friction":
            return m.FaultMsg(friction=float(val))
        if key == "topple":
            return m.FaultMsg(topple=val)
        if key == "slow_step":
            return m.FaultMsg(slow_step_s=float(val))
        if key == "nudge":
            part, _, rest = val.partition("@")
            dxy, _, k = rest.partition("@")
            dx, dy = (float(x) for x in dxy.split(","))
            return m.FaultMsg(nudge=m.NudgeSpec(part=part, xyz_m=(dx, dy, 0.0), at_trajectory=int(k or 0)))
    except (ValueError, ValidationError) as exc:
        raise DriverError(f"--fault {text!r}: {exc}") from exc
    raise DriverError(f"--fault {text!r} is unknown; valid: drop_state, reject_next, delay=S, die_at=F, joint=NAME@F, "
                      "friction=MU, nudge=PART@DX,DY[@K], topple=PART, slow_step=S")


def backend_config(a: argparse.Namespace, limits: RobotLimits) -> MockConfig | SimConfig | NextageConfig:
    """The typed backend config the parsed command line describes (`--backend` is its type)."""
    initial = None if a.initial is None else parse_initial(a.initial, limits.names).tolist()
    faults = [parse_fault(f) for f in a.fault]
    open_s = a.gripper_time if a.gripper_open_time is None else a.gripper_open_time
    if a.backend == "mock":
        data = dict(type="mock", time_factor=a.time_factor, lag_tau_s=a.lag, gripper_open_s=open_s,
                    gripper_close_s=a.gripper_time, initial_q=initial, sim_world=a.sim_world, faults=faults)
    elif a.backend == "sim":
        if not a.sim_world:
            raise DriverError("--backend sim needs --sim-world FILE (the cell writes it: "
                              "`cell bridge CELL --backend sim`)")
        data = dict(type="sim", sim_world=a.sim_world, time_factor=a.time_factor, initial_q=initial, faults=faults)
    else:
        if faults:
            raise DriverError("--fault switches exist only for --backend mock and sim")
        data = dict(type=a.backend, robot=a.nextage_robot, url=a.nextage_url, gripper_open_s=open_s,
                    gripper_close_s=a.gripper_time)
    return parse_backend_config(data)


def run(config: BridgeConfig, limits: RobotLimits, backend: Backend, stop_event: threading.Event | None = None,
        parent_pid: int | None = None) -> None:
    """Serve until stop_event is set, SIGINT/SIGTERM (as the main thread), or process parent_pid is gone."""
    stop_event = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop_event.set())
    with Bridge(config, limits, backend):
        while not stop_event.wait(PARENT_POLL_S):
            # an orphan is re-parented (getppid changes): the process that started us died, even by SIGKILL
            if parent_pid is not None and os.getppid() != parent_pid:
                log.warning("parent process %d is gone: the bridge stops the robot and exits", parent_pid)
                break


def _load_limits(path: str, acceleration: float | None) -> RobotLimits:
    p = Path(path)
    if p.suffix.lower() == ".urdf":
        # controller order, not the URDF's file order: --initial, the wire and the Nextage groups all use it
        return RobotLimits.from_urdf(p, joint_names=CONTROLLER_ORDER,
                                     **({} if acceleration is None else {"acceleration": acceleration}))
    return RobotLimits.from_file(p)


def parse_initial(text: str, names: tuple[str, ...]) -> np.ndarray:
    """--initial value: one finite joint position (rad) per joint, comma-separated, in `names` order."""
    try:
        q = np.array([float(x) for x in text.split(",")], dtype=np.float64)
    except ValueError as exc:
        raise DriverError(f"--initial {text!r}: {exc}; expected {len(names)} comma-separated numbers (rad) for "
                          f"{', '.join(names)}") from exc
    return joint_positions(q, names, "--initial")


def build_parser() -> argparse.ArgumentParser:
    """The bridge's command line (`python -m drivers.bridge --help`)."""
    ap = argparse.ArgumentParser(prog="python -m drivers.bridge", description=main.__doc__)
    ap.add_argument("--cell-id", required=True)
    ap.add_argument("--listen", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    ap.add_argument("--connect", action="append", default=[], help="endpoint to connect to (repeatable)")
    ap.add_argument("--zenoh-config", help="deployment zenoh config file (JSON5: TLS, ACL, ...), merged onto the "
                                           "loopback defaults")
    ap.add_argument("--limits", required=True, help="limits JSON/YAML, or a URDF")
    ap.add_argument("--acceleration", type=float, help="acceleration limit (rad/s^2) when --limits is a URDF")
    ap.add_argument("--backend", choices=["mock", "sim", "nextage"], default="mock")
    ap.add_argument("--time-factor", type=float, default=1.0, help="mock, sim: sim seconds per wall second "
                                                                    "(sim: 0 = as fast as possible)")
    ap.add_argument("--sim-world", help="sim: the world file (robot, table, parts, grippers) the cell writes; "
                                        "mock: kinematic parts from it (sim keys, nudge fault)")
    ap.add_argument("--lag", type=float, default=0.0, help="mock: first-order tracking lag time constant (s)")
    ap.add_argument("--gripper-time", type=float, default=0.5, help="mock, nextage: gripper close time (s), and its "
                                                                     "open time unless --gripper-open-time is given")
    ap.add_argument("--gripper-open-time", type=float, help="mock, nextage: gripper open time (s)")
    ap.add_argument("--initial", help="mock: comma-separated initial joint positions (rad), controller order")
    ap.add_argument("--fault", action="append", default=[], help="mock, test-only: " + parse_fault.__doc__)
    ap.add_argument("--enable-fault-key", action="store_true", help="mock, test-only: serve the robot/fault key")
    ap.add_argument("--nextage-robot", default="RobotHardware0", help="nextage: hrpsys robot name (NextageClient.init)")
    ap.add_argument("--nextage-url", default="", help="nextage: hrpsys name-server URL, e.g. nextage:15005 (empty: "
                                                       "the client's default)")
    ap.add_argument("--state-rate", type=float, default=200.0, help="joint state publish rate (Hz)")
    ap.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS)
    ap.add_argument("--log-level", default="INFO")
    ap.add_argument("--parent-pid", type=int, help="exit (stopping the robot) when this process, our parent, dies")
    return ap


def backend_from_args(a: argparse.Namespace) -> tuple[RobotLimits, Backend]:
    """The limits and the (not yet opened) backend the parsed command line asks for."""
    limits = _load_limits(a.limits, a.acceleration)
    return limits, make_backend(backend_config(a, limits), limits)


def main(argv: list[str] | None = None) -> int:
    """python -m drivers.bridge --cell-id ID --listen tcp/127.0.0.1:PORT --limits FILE --backend mock|nextage"""
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=a.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if not a.listen and not a.connect and not a.zenoh_config:
            raise DriverError("give --listen tcp/127.0.0.1:PORT (or --connect, or --zenoh-config FILE)")
        limits, backend = backend_from_args(a)
        cfg = BridgeConfig(cell_id=a.cell_id, listen=a.listen, connect=a.connect, zenoh_config_file=a.zenoh_config,
                           lease_ms=a.lease_ms, state_rate_hz=a.state_rate,
                           enable_fault_key=a.enable_fault_key or bool(a.fault))
        if a.parent_pid is not None and os.getppid() != a.parent_pid:
            raise DriverError(f"--parent-pid {a.parent_pid} is not this process's parent ({os.getppid()})")
        run(cfg, limits, backend, parent_pid=a.parent_pid)
    except DriverError as exc:
        print(f"bridge: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
