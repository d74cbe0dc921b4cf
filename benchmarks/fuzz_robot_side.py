"""Long fuzz run of the robot side, plus stop latency under a flood; prints counts and latencies.

Every case goes through the real code (tests/fuzz/mutations.py oracles): trajectory, stop/gripper/fault and control
messages, cell-file and plan-file mutations, damaged MCAP recordings, and fuzzed queries to a live mock bridge
process. Counted per kind: cases, accepted, typed errors (the package's own one-line refusals), tracebacks (any
other exception) and hangs (a case still running after --case-timeout). Then a peer process floods a bridge with
pathological payloads while this process's client (alone in it) stops a running trajectory: the stop's reply
latency is measured.

Run: .venv/bin/python benchmarks/fuzz_robot_side.py [--cases 2400] [--seed 0] [--flood-only] [--freeze-rounds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "fuzz"))

from mutations import (CONTROL_DOCS, SMALL_DOCS, INIT_Q, NAMES, Oracles, damage_bytes, damaged_mcap,  # noqa: E402
                       mcap_seed_bytes, mutate_json, new_workdir, small_payload, trajectory_payload)

from cell.processes import end_process  # noqa: E402
from drivers import messages as m  # noqa: E402
from drivers.base import JointTrajectory  # noqa: E402
from drivers.client import ZenohRobotDriver  # noqa: E402
from drivers.zenoh_config import loopback_config, open_session, teardown  # noqa: E402

# share of the cases per kind (sums to 1)
MIX = {"trajectory": 0.22, "stop/gripper/fault": 0.12, "control": 0.12, "cell file": 0.16, "plan file": 0.14,
       "mcap": 0.08, "bridge wire": 0.16}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_bridge(cell_id: str) -> tuple[str, subprocess.Popen]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", cell_id, "--listen", endpoint,
                             "--limits", str(REPO / "cell/assets/nextage_open.urdf"), "--log-level", "ERROR",
                             "--initial", ",".join(str(x) for x in INIT_Q), "--parent-pid", str(os.getpid()),
                             "--enable-fault-key"],
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    deadline = time.monotonic() + 30
    while True:
        drv = ZenohRobotDriver(cell_id, connect=[endpoint])
        try:
            drv.connect(timeout_s=1.0)
            return endpoint, proc
        except Exception:  # noqa: BLE001 - not up yet
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("bridge did not come up")
        finally:
            drv.disconnect()


def run_case(fn, timeout_s: float) -> tuple[str, str]:
    """(verdict, detail): ok | typed | traceback | hang."""
    out: list = []

    def work() -> None:
        try:
            out.append((fn(), ""))
        except Exception:  # noqa: BLE001 - this is what we count
            out.append(("traceback", traceback.format_exc(limit=3)))

    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(timeout_s)
    return out[0] if out else ("hang", "")


def fuzz(n_cases: int, seed: int, case_timeout_s: float) -> tuple[dict, list]:
    oracles = Oracles(new_workdir())
    mcap = mcap_seed_bytes()
    endpoint, proc = start_bridge("fuzz")
    session = open_session(loopback_config([], [endpoint]))
    root = "cell/fuzz/robot"

    def wire(rng: random.Random) -> str:
        key, doc = rng.choice([("trajectory", None), ("gripper", "GripperMsg"), ("stop", "StopMsg"),
                               ("fault", None)])
        payload = trajectory_payload(rng) if doc is None else small_payload(rng, SMALL_DOCS[doc])
        replies = list(session.get(f"{root}/{key}", payload=payload, timeout=5.0))
        if proc.poll() is not None:
            raise RuntimeError(f"bridge died (exit {proc.returncode})")
        if not any(r.ok is not None for r in replies):
            raise RuntimeError(f"no reply on {key}")
        return "typed"

    makers = {
        "trajectory": lambda rng: oracles.trajectory(trajectory_payload(rng)),
        "stop/gripper/fault": lambda rng: oracles.small(*(lambda n: (n, small_payload(rng, SMALL_DOCS[n])))(
            rng.choice(sorted(SMALL_DOCS)))),
        "control": lambda rng: oracles.control(*(lambda n: (n, small_payload(rng, CONTROL_DOCS[n])))(
            rng.choice(sorted(CONTROL_DOCS)))),
        "cell file": lambda rng: oracles.cell_file(mutate_json(oracles.cell_doc, rng, rng.randint(1, 4))),
        "plan file": lambda rng: oracles.plan_file(
            (lambda t: damage_bytes(t.encode(), rng) if rng.random() < 0.3 else t)(
                json.dumps(mutate_json(oracles.plan_doc, rng, rng.randint(1, 4))))),
        "mcap": lambda rng: oracles.mcap(damaged_mcap(mcap, rng)),
        "bridge wire": wire,
    }
    counts = {k: Counter() for k in MIX}
    examples: list = []
    try:
        k = 0
        for kind, share in MIX.items():
            for _ in range(round(share * n_cases)):
                case_seed = seed * 1_000_003 + k
                k += 1
                verdict, detail = run_case(lambda: makers[kind](random.Random(case_seed)), case_timeout_s)
                counts[kind][verdict] += 1
                if verdict in ("traceback", "hang") and len(examples) < 10:
                    examples.append((kind, case_seed, verdict, detail.strip().splitlines()[-1:] if detail else ""))
    finally:
        session.close()
        end_process(proc)
    return counts, examples


def min_jerk(q0, joint: int, dq: float, duration_s: float) -> JointTrajectory:
    t = np.linspace(0.0, duration_s, int(round(duration_s * 200)) + 1)
    s = t / duration_s
    q = np.tile(q0, (len(t), 1))
    v = np.zeros_like(q)
    a = np.zeros_like(q)
    q[:, joint] += dq * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v[:, joint] = dq * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    a[:, joint] = dq * (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    return JointTrajectory(NAMES, t, q, v, a)


def _when_free(send, timeout_s: float = 20.0):
    """send() again while the bridge is still busy checking the flood's last messages (bounded)."""
    from drivers.errors import TrajectoryRejected
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return send()
        except TrajectoryRejected as exc:
            if not any(v.kind == "busy" for v in exc.violations) or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


FLOOD_PHASE_S = 30.0     # one flood phase of the peer ends after this long, or FLOOD_PHASE_GETS gets per thread
FLOOD_PHASE_GETS = 2000
FLOOD_PEER_S = 900.0     # the flooding peer process exits after this long, whatever it was told


def flood_payloads() -> dict[str, bytes | None]:
    """Pathological payloads per flood kind (None: no flood)."""
    return {
        "none": None,
        "20k unknown joints": b'{"version": 1, "id": "f", "joint_names": ' + json.dumps(
            [f"J{i}" for i in range(20000)]).encode() + b"}",
        "400k schema errors": b'{"version": 1, "id": "g", "times": [' + b'"x",' * 400000 + b'"x"]}',
        "4 MiB junk": b"\x00" * (m.MAX_PAYLOAD_BYTES - 16),
        "32 MiB (over the cap)": b"[" + b"0.0," * (8 * 1024 * 1024) + b"0]",
    }


def flood_peer(endpoint: str, kind: str) -> int:
    """The hostile peer, a process of its own: on "go" two threads flood the bridge's trajectory and gripper keys
    until "halt" (bounded in gets and time); answers "flooding" / "idle"; exits on EOF or after FLOOD_PEER_S."""
    watchdog = threading.Timer(FLOOD_PEER_S, lambda: os._exit(3))
    watchdog.daemon = True
    watchdog.start()
    junk = flood_payloads()[kind]
    session = open_session(loopback_config([], [endpoint]))
    halt = threading.Event()
    answered, count_lock = Counter(), threading.Lock()

    def spam() -> None:
        deadline = time.monotonic() + FLOOD_PHASE_S
        for _ in range(FLOOD_PHASE_GETS):
            if halt.is_set() or time.monotonic() > deadline:
                return
            for key in ("trajectory", "gripper"):
                replies = list(session.get(f"cell/flood/robot/{key}", payload=junk, timeout=2.0))
                with count_lock:
                    answered.update(sent=1, answered=int(any(r.ok is not None for r in replies)))
            time.sleep(0.001)

    print("ready", flush=True)
    threads: list[threading.Thread] = []
    for line in sys.stdin:
        if line.strip() == "go":
            halt.clear()
            answered.clear()
            threads = [threading.Thread(target=spam, daemon=True) for _ in range(2)]
            for t in threads:
                t.start()
            print("flooding", flush=True)
        elif line.strip() == "halt":
            halt.set()
            for t in threads:
                t.join(10)
            print(f"idle {answered['sent']} {answered['answered']}", flush=True)
    halt.set()
    for t in threads:
        t.join(10)
    teardown(session)
    return 0


def _tell(peer: subprocess.Popen, word: str, expect: str, timeout_s: float = 30.0) -> list[str]:
    """Send a command line to the flooding peer and wait (bounded) for its answer line; the words after `expect`."""
    if word:
        peer.stdin.write(f"{word}\n".encode())
        peer.stdin.flush()
    ready, _, _ = select.select([peer.stdout], [], [], timeout_s)
    words = (peer.stdout.readline().decode().split() if ready else []) or [""]
    if words[0] != expect:
        raise RuntimeError(f"flooding peer answered {' '.join(words)!r} to {word or 'start'!r} (expected {expect!r}, "
                           f"exit code {peer.poll()})")
    return words[1:]


def flood_latency(rounds: int) -> None:
    """Print the stop reply latency of this process's client while a peer process floods the bridge, per flood
    kind (a fresh bridge each); a stop that got no reply, or a bridge lost to its 1 s lease, is counted as failed."""
    print(f"{'flood':<24}{'stops':>6}{'first ms':>9}{'median ms':>10}{'p95 ms':>8}{'max ms':>8}{'failed':>8}"
          f"{'flood gets':>12}{'answered':>10}")
    for name, junk in flood_payloads().items():
        endpoint, proc = start_bridge("flood")
        peer = None
        lat, failed, gets = [], 0, Counter()
        try:
            if junk is not None:
                peer = subprocess.Popen([sys.executable, __file__, "--flood-peer", name, "--endpoint", endpoint],
                                        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        env={**os.environ, "PYTHONPATH": str(REPO)})
                _tell(peer, "", "ready", 60.0)
            with ZenohRobotDriver("flood", connect=[endpoint]) as drv:
                for _ in range(rounds):
                    flooding = False
                    try:
                        st = drv.state()
                        handle = _when_free(lambda: drv.execute_async(min_jerk(st.positions, 3, 0.2, 1.5)))
                        if peer is not None:
                            _tell(peer, "go", "flooding")
                            flooding = True
                        time.sleep(0.4)
                        t0 = time.monotonic()
                        drv.stop()
                        lat.append(time.monotonic() - t0)
                        handle.wait(3.0)
                    except Exception as exc:  # noqa: BLE001 - counted, reported below
                        failed += 1
                        print(f"  {name}: {type(exc).__name__}: {str(exc)[:120]}")
                    finally:
                        if flooding:
                            sent, ok = _tell(peer, "halt", "idle")
                            gets.update(sent=int(sent), answered=int(ok))
                    if not drv.is_connected:
                        failed += rounds - len(lat) - failed
                        break
                    back = drv.state().positions
                    _when_free(lambda: drv.execute(min_jerk(back, 3, INIT_Q[3] - back[3], 1.5), timeout_s=5.0))
        except Exception as exc:  # noqa: BLE001 - the bridge was lost: reported as failed stops
            print(f"  {name}: {type(exc).__name__}: {str(exc)[:120]}")
            failed = rounds - len(lat)
        finally:
            if peer is not None:
                peer.stdin.close()
                end_process(peer)
            end_process(proc)
        ms = np.array(lat) * 1e3 if lat else np.array([np.nan])
        print(f"{name:<24}{len(lat):>6}{ms[0]:>9.1f}{np.median(ms):>10.1f}{np.percentile(ms, 95):>8.1f}"
              f"{ms.max():>8.1f}{failed:>8}{gets['sent']:>12}{gets['answered']:>10}", flush=True)


def freeze_exit(rounds: int) -> None:
    """Print how long a client process takes to exit after its bridge is SIGSTOPped mid-trajectory (it gives up
    at the 1 s lease, closes with a 0.3 s bound and exits without zenoh's exit wait)."""
    import signal
    times, bad = [], []
    endpoint, proc = start_bridge("freeze")
    try:
        for k in range(rounds):
            with ZenohRobotDriver("freeze", connect=[endpoint]) as drv:
                q0 = drv.state().positions
            path = Path(f"/tmp/fuzz_freeze_{os.getpid()}.json")
            path.write_text(m.trajectory_to_msg(min_jerk(q0, 3, 0.2 * (-1) ** k, 4.0), "x").model_dump_json())
            child = subprocess.Popen([sys.executable, str(REPO / "tests/drivers/client_proc.py"), "freeze", endpoint,
                                      str(path), "wait"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})
            try:
                if not child.stdout.readline().startswith(b"accepted"):
                    bad.append("not accepted")
                    continue
                time.sleep(0.3)
                t0 = time.monotonic()
                os.kill(proc.pid, signal.SIGSTOP)
                lines = [x.decode().strip() for x in child.stdout]
                child.wait(20)
                times.append(time.monotonic() - t0)
                if lines != ["lost", "disconnected"]:
                    bad.append(str(lines))
            finally:
                os.kill(proc.pid, signal.SIGCONT)
                if child.poll() is None:
                    child.kill()
                    child.wait(5)
                child.stdout.close()
                path.unlink(missing_ok=True)
            time.sleep(2.0)          # the bridge stops the orphaned trajectory
    finally:
        end_process(proc)
    ms = np.array(times) * 1e3 if times else np.array([np.nan])
    print(f"client exit after a SIGSTOP of its bridge, {len(times)} rounds, load {os.getloadavg()[0]:.2f}: "
          f"median {np.median(ms):.0f} ms, p95 {np.percentile(ms, 95):.0f} ms, max {ms.max():.0f} ms, "
          f"over 1500 ms: {int((ms > 1500).sum())}; unexpected: {bad}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case-timeout", type=float, default=20.0, help="s after which a case counts as a hang")
    ap.add_argument("--flood-rounds", type=int, default=10)
    ap.add_argument("--flood-only", action="store_true", help="skip the fuzz cases")
    ap.add_argument("--freeze-rounds", type=int, default=10, help="client exits measured after a bridge SIGSTOP")
    ap.add_argument("--flood-peer", choices=sorted(flood_payloads()), help=argparse.SUPPRESS)  # the peer process
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.flood_peer:
        return flood_peer(a.endpoint, a.flood_peer)
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min) on "
          f"{os.cpu_count()} cores")
    t0 = time.monotonic()
    counts, examples = fuzz(0 if a.flood_only else a.cases, a.seed, a.case_timeout)
    print(f"\nfuzz: {sum(sum(c.values()) for c in counts.values())} cases in {time.monotonic() - t0:.0f} s "
          f"(seed {a.seed})")
    print(f"{'kind':<20}{'cases':>7}{'accepted':>10}{'typed':>8}{'traceback':>11}{'hang':>6}")
    total = Counter()
    for kind, c in counts.items():
        total.update(c)
        print(f"{kind:<20}{sum(c.values()):>7}{c['ok']:>10}{c['typed']:>8}{c['traceback']:>11}{c['hang']:>6}")
    print(f"{'total':<20}{sum(total.values()):>7}{total['ok']:>10}{total['typed']:>8}{total['traceback']:>11}"
          f"{total['hang']:>6}")
    for ex in examples:
        print("  example:", ex)
    print(f"\nstop reply latency while a peer process floods the bridge ({a.flood_rounds} stops each), "
          f"load {os.getloadavg()[0]:.2f}")
    flood_latency(a.flood_rounds)
    if a.freeze_rounds:
        freeze_exit(a.freeze_rounds)
    return 0 if total["traceback"] == 0 and total["hang"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
