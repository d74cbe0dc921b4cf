"""Driver-layer timings over real zenoh on loopback with the mock bridge as a separate process; prints a table.

Run: .venv/bin/python benchmarks/bench_drivers.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell.processes import end_process  # noqa: E402
from drivers.base import JointTrajectory  # noqa: E402
from drivers.client import ZenohRobotDriver  # noqa: E402
from drivers.limits import CONTROLLER_ORDER, RobotLimits  # noqa: E402

INIT_Q = [0, 0, 0, -0.010472, 0, -1.745329, 0.26529, 0.164061, 0.055851,
          0.010472, 0, -1.745329, -0.26529, 0.164061, -0.055851]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def min_jerk(q0: np.ndarray, joint: int, dq: float, duration_s: float, names) -> JointTrajectory:
    t = np.linspace(0.0, duration_s, int(round(duration_s * 200)) + 1)
    s = t / duration_s
    d = np.zeros(len(q0))
    d[joint] = dq
    return JointTrajectory(tuple(names), t, q0 + (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None] * d,
                           ((30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s)[:, None] * d,
                           ((60 * s - 180 * s**2 + 120 * s**3) / duration_s**2)[:, None] * d)


class Bridge:
    """A bridge child process, always terminated on exit."""

    def __init__(self, limits_file: str, *extra: str) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc = subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", "bench", "--listen",
                                      self.endpoint, "--limits", limits_file, "--initial", ",".join(map(str, INIT_Q)),
                                      "--log-level", "ERROR", *extra], cwd=REPO,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})

    def client(self) -> ZenohRobotDriver:
        drv = ZenohRobotDriver("bench", connect=[self.endpoint])
        deadline = time.monotonic() + 15
        while True:
            try:
                drv.connect(timeout_s=1.0)
                return drv
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def __enter__(self) -> "Bridge":
        return self

    def __exit__(self, *exc) -> None:
        end_process(self.proc)


def stats(xs) -> str:
    a = np.asarray(xs) * 1e3
    return f"median {np.median(a):7.2f}  p95 {np.percentile(a, 95):7.2f}  max {a.max():7.2f}  (n={len(a)})"


def main() -> None:
    logging.basicConfig(level=logging.CRITICAL)      # the killed bridges are expected: keep the table readable
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    n = 10 if ap.parse_args().quick else 30
    limits = RobotLimits.from_urdf(REPO / "cell/assets/nextage_open.urdf", joint_names=CONTROLLER_ORDER)
    names = limits.names
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        lf = os.path.join(tmp, "limits.json")
        limits.save(lf)
        with Bridge(lf, "--time-factor", "20") as b:
            drv = b.client()
            lat, stop_rt = [], []
            for i in range(n):
                q0 = drv.state().positions
                traj = min_jerk(q0, 3 + i % 6, 0.05 * (-1) ** i, 1.0, names)
                t0 = time.perf_counter()
                handle = drv.execute_async(traj)
                lat.append(time.perf_counter() - t0)
                handle.wait(2.0)
                t0 = time.perf_counter()
                drv.stop()
                stop_rt.append(time.perf_counter() - t0)
            rows.append(("execute -> accepted reply (15 joints, 201 samples)", stats(lat)))
            rows.append(("stop query round trip (idle)", stats(stop_rt)))
            arrivals = []
            sub = drv._session.declare_subscriber(drv.keys.state, lambda s: arrivals.append(time.perf_counter()))
            time.sleep(3.0)
            sub.undeclare()
            gaps = np.diff(arrivals)
            rows.append(("state rate (Hz, 3 s window, 200 Hz nominal)",
                         f"{len(gaps) / (arrivals[-1] - arrivals[0]):.1f}"))
            rows.append(("state inter-arrival (ms)", stats(gaps) + f"  std {np.std(gaps) * 1e3:.2f}"))
            drv.disconnect()

        with Bridge(lf) as b:
            drv = b.client()
            j = names.index("RARM_JOINT0")
            react, peak = [], []
            for i in range(max(5, n // 3)):
                q0 = drv.state().positions
                vs: list = []
                sub = drv._session.declare_subscriber(drv.keys.state, lambda s: vs.append(
                    (time.perf_counter(),
                     *(json.loads(s.payload.to_bytes())[k][j] for k in ("positions", "velocities")))))
                sign = (-1) ** i
                traj = min_jerk(q0, j, 0.4 * sign, 1.0, names)
                handle = drv.execute_async(traj)
                time.sleep(0.3)                           # accelerating phase: |v| still rising
                t_stop = time.perf_counter()
                drv.stop()
                handle.wait(3.0)
                sub.undeclare()
                after = [(t, q, v) for t, q, v in vs if t >= t_stop]
                # where the plan would be at this position, and how fast it would move there
                qs, order = traj.positions[:, j], np.argsort(traj.positions[:, j])
                planned_v = lambda q: np.interp(q, qs[order], traj.velocities[order, j])  # noqa: E731
                react.append(next(t for t, q, v in after if abs(v - planned_v(q)) > 0.01) - t_stop)
                peak.append(max(after, key=lambda r: abs(r[2]))[0] - t_stop)
            rows.append(("stop command -> state leaves the plan (|dv| > 0.01 rad/s)", stats(react)))
            rows.append(("stop command -> velocity peak (decel starts; a0/jerk_max)", stats(peak)))
            drv.disconnect()

        kill_t, freeze_t = [], []
        for i in range(max(3, n // 6)):
            with Bridge(lf) as b:
                drv = b.client()
                b.proc.send_signal(signal.SIGKILL)
                t0 = time.perf_counter()
                while drv.is_connected and time.perf_counter() - t0 < 5:
                    time.sleep(0.0005)
                kill_t.append(time.perf_counter() - t0)
                drv.disconnect()
        for i in range(3):
            with Bridge(lf) as b:
                drv = b.client()
                b.proc.send_signal(signal.SIGSTOP)
                t0 = time.perf_counter()
                while drv.is_connected and time.perf_counter() - t0 < 5:
                    time.sleep(0.001)
                freeze_t.append(time.perf_counter() - t0)
                b.proc.send_signal(signal.SIGKILL)
                drv.disconnect()
        rows.append(("dead bridge detected: SIGKILL (socket closes)", stats(kill_t)))
        rows.append(("dead bridge detected: SIGSTOP (1000 ms lease)", stats(freeze_t)))

    w = max(len(r[0]) for r in rows)
    print(f"{'measurement'.ljust(w)}  value (ms unless noted)")
    print("-" * (w + 60))
    for k, v in rows:
        print(f"{k.ljust(w)}  {v}")


if __name__ == "__main__":
    main()
