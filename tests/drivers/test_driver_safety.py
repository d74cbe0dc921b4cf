"""Safety of the robot side: stops inside the limits, recovery, honest velocities, frozen bridges, orphaned bridges."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from ruckig import ControlInterface, InputParameter, Ruckig, Trajectory

from drivers import messages as m
from drivers.backends.mock import MockBackend
from drivers.base import ExecutionStatus, JointTrajectory
from drivers.errors import TrajectoryRejected
from drivers.motion import plan_stop, stop_extent
from drivers.validation import trajectory_violations
from drivers.zenoh_config import loopback_config


def _kinds(violations) -> set[str]:
    return {v.kind for v in violations}


def bang_bang(q0: np.ndarray, j: int, q_end: float, acc: float, names, rate_hz: float = 200.0) -> JointTrajectory:
    """Rest-to-rest move of joint j at +acc then -acc (infinite jerk at the switch), sampled exactly."""
    d = q_end - q0[j]
    T = 2 * np.sqrt(abs(d) / acc)
    t = np.linspace(0.0, T, int(np.ceil(T * rate_hz)) + 1)
    s, a_s = np.sign(d), acc * np.sign(d)
    first = t <= T / 2
    qj = np.where(first, q0[j] + a_s * t**2 / 2, q_end - a_s * (T - t) ** 2 / 2)
    vj = np.where(first, a_s * t, a_s * (T - t))
    aj = np.where(first, a_s, -a_s)
    aj[-1] = 0.0
    q = np.tile(q0, (len(t), 1))
    v = np.zeros_like(q)
    a = np.zeros_like(q)
    q[:, j], v[:, j], a[:, j] = qj, vj, aj
    assert s != 0
    return JointTrajectory(tuple(names), t, q, v, a)


# ---- 1: the safe stop and the position limits ------------------------------------------------------------------
def test_stop_extent_matches_ruckigs_own_stop_everywhere():
    rng = np.random.default_rng(7)
    for k in range(400):
        A, J = rng.uniform(0.5, 5), rng.uniform(5, 60)
        v, a = rng.uniform(-3, 3) * (k % 3 != 0) + rng.uniform(-0.05, 0.05) * (k % 3 == 0), rng.uniform(-A, A)
        inp = InputParameter(1)
        inp.control_interface = ControlInterface.Velocity
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v], [a]
        inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [max(3.0, abs(v))], [A], [J]
        traj = Trajectory(1)
        Ruckig(1).calculate(inp, traj)
        lo, hi = stop_extent(np.zeros(1), np.array([v]), np.array([a]), np.array([A]), np.array([J]))
        e = traj.position_extrema[0]
        assert lo[0] == pytest.approx(e.min, abs=1e-9) and hi[0] == pytest.approx(e.max, abs=1e-9)


def test_trajectory_whose_stop_would_pass_a_limit_is_refused_at_admission(h, limits):
    j = h.NAMES.index("HEAD_JOINT0")
    # ends 0.5 mrad inside the limit at the acceleration limit: braking with finite jerk from near the velocity
    # peak (still accelerating) needs far more room than the trajectory's own instant switch to -a_max
    traj = bang_bang(h.INIT_Q, j, limits.upper[j] - 5e-4, limits.acceleration[j], h.NAMES)
    v = trajectory_violations(m.trajectory_to_msg(traj, "x"), limits, h.INIT_Q, np.zeros(15))
    stop = [x for x in v if x.kind == "stop_leaves_limits"]
    assert [x.joint for x in stop] == ["HEAD_JOINT0"], v
    assert stop[0].value > 0.05 and "HEAD_JOINT0" in stop[0].message
    # the stop that was the problem: from just before the peak it would end this far past the limit
    i = int(0.49 * len(traj.times_s))
    p = plan_stop(traj.positions[i], traj.velocities[i], traj.accelerations[i], limits.velocity, limits.acceleration,
                  limits.jerk)
    assert p.trajectory.position_extrema[j].max > limits.upper[j] + 0.05


def test_a_gentler_trajectory_near_the_limit_is_admitted_and_every_stop_from_it_stays_inside(h, limits):
    j = h.NAMES.index("HEAD_JOINT0")
    q1 = h.INIT_Q.copy()
    q1[j] = limits.upper[j] - 5e-4
    traj = h.min_jerk(h.INIT_Q, q1, 2.5)
    assert trajectory_violations(m.trajectory_to_msg(traj, "x"), limits, h.INIT_Q, np.zeros(15)) == []
    for i in range(0, len(traj.times_s), 25):
        p = plan_stop(traj.positions[i], traj.velocities[i], traj.accelerations[i], limits.velocity,
                      limits.acceleration, limits.jerk, limits.lower, limits.upper)
        ext = p.trajectory.position_extrema
        assert all(limits.lower[k] - 1e-9 <= e.min and e.max <= limits.upper[k] + 1e-9 for k, e in enumerate(ext))


def test_stop_that_the_straight_line_sync_would_push_past_a_limit_uses_per_joint_profiles(limits):
    # joint 0 moves slowly right next to its limit, joint 1 fast: a phase-synchronised stop stretches joint 0's
    # braking to joint 1's duration and carries it past its limit
    A, J = limits.acceleration[:2], limits.jerk[:2]
    v = np.array([0.4, 1.9])
    _, hi = stop_extent(np.zeros(2), v, np.zeros(2), A, J)
    q = np.array([limits.upper[0] - hi[0] - 1e-4, 0.0])
    sub = [np.asarray(x)[:2] for x in (limits.velocity, limits.acceleration, limits.jerk, limits.lower, limits.upper)]
    straight = plan_stop(q, v, np.zeros(2), *sub[:3])
    assert straight.trajectory.position_extrema[0].max > limits.upper[0]          # what the old stop did
    safe = plan_stop(q, v, np.zeros(2), *sub)
    assert safe.trajectory.position_extrema[0].max <= limits.upper[0]
    assert safe.at(safe.duration_s)[1] == pytest.approx(np.zeros(2))


def test_a_joint_outside_its_limits_may_only_come_back_slowly(h, limits):
    j = h.NAMES.index("HEAD_JOINT0")
    q_out = h.INIT_Q.copy()
    q_out[j] = limits.upper[j] + 0.05
    back = q_out.copy()
    back[j] = limits.upper[j] - 0.05
    slow = trajectory_violations(m.trajectory_to_msg(h.min_jerk(q_out, back, 3.0), "x"), limits, q_out)
    assert slow == []                                                   # 0.1 rad in 3 s: peak 0.06 rad/s
    fast = trajectory_violations(m.trajectory_to_msg(h.min_jerk(q_out, back, 0.5), "x"), limits, q_out)
    assert "recovery_too_fast" in _kinds(fast)
    further = q_out.copy()
    further[j] += 0.01
    out = trajectory_violations(m.trajectory_to_msg(h.min_jerk(q_out, further, 3.0), "x"), limits, q_out)
    assert "position_high" in _kinds(out)
    elsewhere = q_out.copy()
    elsewhere[3] += 0.1                        # another joint moves, this one holds
    assert trajectory_violations(m.trajectory_to_msg(h.min_jerk(q_out, elsewhere, 2.0), "x"), limits, q_out) == []


@pytest.mark.slow
def test_recovery_move_runs_on_a_bridge_whose_robot_starts_outside(start_bridge, limits, h):
    j = h.NAMES.index("HEAD_JOINT0")
    q_out = h.INIT_Q.copy()
    q_out[j] = limits.upper[j] + 0.05
    b = start_bridge("--initial", ",".join(str(x) for x in q_out))
    with b.client() as drv:
        assert drv.state().positions[j] == pytest.approx(q_out[j])          # the mock does not hide it
        ordinary = q_out.copy()
        ordinary[j] = limits.upper[j] - 0.3
        with pytest.raises(TrajectoryRejected) as exc:
            drv.execute_async(h.min_jerk(q_out, ordinary, 1.0))
        assert "recovery_too_fast" in _kinds(exc.value.violations)
        back = q_out.copy()
        back[j] = limits.upper[j] - 0.02
        report = drv.execute(h.min_jerk(q_out, back, 2.0), timeout_s=6.0)
        assert report.status is ExecutionStatus.DONE, report.message
        assert limits.lower[j] < drv.state().positions[j] < limits.upper[j]


# ---- 3: claimed velocities must be the real ones -----------------------------------------------------------------
def _ramp_claiming_rest(q0: np.ndarray, j: int, speed: float, duration_s: float, names) -> JointTrajectory:
    t = np.linspace(0.0, duration_s, int(duration_s * 200) + 1)
    q = np.tile(q0, (len(t), 1))
    q[:, j] += speed * t
    return JointTrajectory(tuple(names), t, q, np.zeros_like(q), np.zeros_like(q))


def test_trajectory_claiming_zero_velocity_while_moving_is_refused(h, limits):
    j = h.NAMES.index("RARM_JOINT0")
    traj = _ramp_claiming_rest(h.INIT_Q, j, 0.2, 0.5, h.NAMES)
    v = trajectory_violations(m.trajectory_to_msg(traj, "x"), limits, h.INIT_Q, np.zeros(15))
    bad = [x for x in v if x.kind == "velocity_inconsistent"]
    assert [x.joint for x in bad] == ["RARM_JOINT0"] and bad[0].value == pytest.approx(0.2, rel=1e-6)


def test_mock_reports_the_velocity_of_its_real_motion_not_the_claimed_one(h, limits):
    j = h.NAMES.index("RARM_JOINT0")
    mock = MockBackend(limits, initial_q=h.INIT_Q)
    mock.open()
    try:
        mock.start(_ramp_claiming_rest(h.INIT_Q, j, 0.2, 1.0, h.NAMES))    # straight to the robot, unchecked
        time.sleep(0.4)
        st = mock.state()
        assert st.v[j] == pytest.approx(0.2, abs=0.02)
        assert mock.stop("test") > 0.05                                    # a real, jerk-limited brake from 0.2
    finally:
        mock.close()


# ---- 5: a frozen bridge ----------------------------------------------------------------------------------------
def _client_process(b, h, path, mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(h.REPO / "tests/drivers/client_proc.py"), b.cell_id, b.endpoint,
                             str(path), mode], cwd=h.REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={"PYTHONPATH": str(h.REPO), "PATH": "/usr/bin:/bin"})


def _trajectory_file(b, h, tmp_path, duration_s: float):
    with b.client() as drv:
        st = drv.state()
        q1 = st.positions.copy()
        q1[3] += 0.1 * duration_s
        path = tmp_path / "traj.json"
        path.write_text(m.trajectory_to_msg(h.min_jerk(st.positions, q1, duration_s), "x").model_dump_json())
    return path


def test_the_budget_for_giving_up_on_a_frozen_bridge_is_under_1_5_s():
    """Lease expiry, then a close bounded shorter once the bridge is lost, then an exit that does not wait for zenoh:
    1.0 + 0.1 + 0 s. (The wall time of the whole client process is in benchmarks/fuzz_robot_side.py --freeze-rounds.)"""
    from drivers.client import LOST_CLOSE_TIMEOUT_S
    from drivers.zenoh_config import CLOSE_TIMEOUT_S, DEFAULT_LEASE_MS, close_session
    assert close_session.__defaults__ == (CLOSE_TIMEOUT_S,)
    assert DEFAULT_LEASE_MS / 1000 + LOST_CLOSE_TIMEOUT_S <= 1.1 and LOST_CLOSE_TIMEOUT_S < CLOSE_TIMEOUT_S


@pytest.mark.slow
def test_a_client_process_lets_go_of_a_sigstopped_bridge_and_exits_without_waiting_for_it(start_bridge, h, tmp_path):
    b = start_bridge()
    child = _client_process(b, h, _trajectory_file(b, h, tmp_path, 5.0), "wait")
    try:
        assert child.stdout.readline().startswith(b"accepted")
        time.sleep(0.3)
        b.kill(signal.SIGSTOP)
        lines = [line.decode().strip() for line in child.stdout]
        code = child.wait(timeout=20)
        err = child.stderr.read().decode()
    finally:
        b.kill(signal.SIGCONT)
        if child.poll() is None:
            child.kill()
            child.wait(5)
        child.stdout.close()
        child.stderr.close()
    # seen as lost, the session let go of, and the process ended without zenoh's exit wait (no interpreter teardown)
    assert lines == ["lost", "disconnected"] and code == 0, (lines, code, err)
    assert "close still waits for a peer" in err, err


@pytest.mark.slow
def test_a_client_process_whose_bridge_is_fine_exits_normally(start_bridge, h, tmp_path):
    b = start_bridge()
    child = _client_process(b, h, _trajectory_file(b, h, tmp_path, 0.5), "wait")
    try:
        lines = [line.decode().strip() for line in child.stdout]
        code = child.wait(timeout=20)
        err = child.stderr.read().decode()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(5)
        child.stdout.close()
        child.stderr.close()
    # the interpreter's own teardown runs, unless the close outlived its bound (a heavily loaded machine)
    stuck = "close still waits for a peer" in err
    expected = ["accepted", "done", "disconnected"] + ([] if stuck else ["teardown"])
    assert [x.split()[0] for x in lines] == expected and code == 0, (lines, err)


@pytest.mark.slow
def test_mock_never_jumps_after_its_process_was_frozen(start_bridge, h):
    b = start_bridge()
    with b.client() as drv:
        j = h.NAMES.index("RARM_JOINT0")
        st = drv.state()
        q1 = st.positions.copy()
        q1[j] += 0.6
        seen: list = []
        sub = drv._session.declare_subscriber(drv.keys.state, h.record(seen))
        handle = drv.execute_async(h.min_jerk(st.positions, q1, 3.0))
        time.sleep(1.2)                                   # near full speed (0.375 rad/s peak)
        b.kill(signal.SIGSTOP)
        time.sleep(0.5)                                   # shorter than the 1 s lease: the sessions survive
        b.kill(signal.SIGCONT)
        report = handle.wait(6.0)
        sub.undeclare()
    assert report.status is ExecutionStatus.DONE, report   # a short freeze only delays the motion
    assert report.elapsed_s > 3.0 + 0.3
    q = np.array([s["positions"][j] for _, s in seen])
    steps = np.abs(np.diff(q))
    assert steps.max() < 0.02, steps.max()                # 0.5 s at 0.37 rad/s would be a 0.19 rad jump


@pytest.mark.slow
def test_a_trajectory_orphaned_by_a_long_freeze_is_stopped_without_a_jump(start_bridge, h):
    b = start_bridge()
    # a watcher whose own lease (10 s) outlives the freeze, so it keeps hearing the bridge afterwards
    watcher = zenoh.open(loopback_config([], [b.endpoint], lease_ms=10000))
    states: list = []
    events: list = []
    watcher.declare_subscriber(f"cell/{b.cell_id}/robot/state", h.record(states))
    watcher.declare_subscriber(f"cell/{b.cell_id}/robot/events", h.record(events))
    try:
        with b.client() as drv:
            j = h.NAMES.index("RARM_JOINT0")
            st = drv.state()
            q1 = st.positions.copy()
            q1[j] += 0.6
            drv.execute_async(h.min_jerk(st.positions, q1, 3.0))
            time.sleep(1.2)
            b.kill(signal.SIGSTOP)
            time.sleep(1.6)                               # longer than the lease: the commander gives it up
            b.kill(signal.SIGCONT)
            assert h.wait_until(lambda: any(e["kind"] in ("stopped", "done") for _, e in events), 8.0)
    finally:
        watcher.close()
    end = next(e for _, e in events if e["kind"] in ("stopped", "done"))
    assert end["kind"] == "stopped", end
    q = np.array([s["positions"][j] for _, s in states])
    assert np.abs(np.diff(q)).max() < 0.02
    assert q[-1] < q1[j] - 0.1                           # it stopped on the way, it did not finish the move


# ---- 6: the bridge dies with its parent ---------------------------------------------------------------------------
PARENT = """
import subprocess, sys, os, time
p = subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", "orphan", "--listen", sys.argv[1],
                      "--limits", sys.argv[2], "--log-level", "WARNING", "--parent-pid", str(os.getpid())])
print(p.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_bridge_exits_when_the_process_that_started_it_dies(h, limits_file, sig):
    port = h.free_port()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, f"tcp/127.0.0.1:{port}", str(limits_file)],
                              cwd=h.REPO, stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": str(h.REPO)})
    bridge_pid = int(parent.stdout.readline())
    try:
        assert h.wait_until(lambda: _reachable("orphan", port), 10.0, step_s=0.1), "the bridge did not come up"
        parent.send_signal(sig)
        parent.wait(5)
        assert h.wait_until(lambda: not _alive(bridge_pid), 5.0), "the bridge outlived its parent"
    finally:
        if _alive(bridge_pid):
            os.kill(bridge_pid, signal.SIGKILL)
        parent.stdout.close()


def _reachable(cell_id: str, port: int) -> bool:
    from drivers.client import ZenohRobotDriver
    drv = ZenohRobotDriver(cell_id, connect=[f"tcp/127.0.0.1:{port}"])
    try:
        drv.connect(timeout_s=0.5)
        return True
    except Exception:  # noqa: BLE001 - not up yet
        return False
    finally:
        drv.disconnect()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_every_bridge_the_cell_starts_watches_its_parent():
    import inspect

    from cell import robot_link
    assert '"--parent-pid", str(os.getpid())' in inspect.getsource(robot_link.bridge_process)
