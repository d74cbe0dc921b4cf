"""Every benchmark (benchmarks/*.py) runs as a process at a tiny size and prints its table: the header and the
rows it promises, with the numbers in them. The sizes are smoke sizes; the figures themselves mean nothing here."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from tests.smoke_run import REPO, rows, run_script, script_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]
NUM = r"-?[\d,]+(\.\d+)?"


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    return script_env(tmp_path_factory.mktemp("xdg"))


def test_bench_timing(env):
    out = run_script("benchmarks/bench_timing.py", "--repeats", "1", env=env)
    assert rows(out, r"segment +kind +N wp +time ms"), out
    segments = rows(out, rf"(right|left)_\w+ +(joint|cartesian) +\d+ +{NUM} +{NUM} +{NUM} +{NUM} +{NUM} +(-|{NUM})$")
    assert len(segments) == 12, out
    assert rows(out, r"whole plan: 12 segments \+ 4 gripper actions timed in .* ok = True$"), out
    assert len(rows(out, rf" +(6|7|15) +{NUM} +{NUM} +{NUM}$")) == 3, out


def test_bench_foundation(env):
    out = run_script("benchmarks/bench_foundation.py", "--quick", env=env)
    assert rows(out, r"measure +value +note$"), out
    assert len(rows(out, rf"batched IK, 100 (random reachable|hand-down over table), (right|left) +{NUM} targets/s"
                         rf" +solved {NUM} %$")) == 4, out
    assert len(rows(out, rf"single IK \(pinocchio\), (right|left) +{NUM} ms/solve +solved [0-5]/5$")) == 2, out
    assert len(rows(out, rf"collision check, .* +{NUM} us/check +")) == 2, out


def test_bench_assembly(env):
    out = run_script("benchmarks/bench_assembly.py", "--repeats", "1", env=env)
    assert rows(out, r"run +median s +min s +candidates / accepted / by reason$"), out
    table = rows(out, rf"(cold|warm|warm\+|cached|phase 1 only) +{NUM} +{NUM} +\d+ / \d+ / accepted=\d+")
    assert len(table) == 5, out
    assert rows(out, r"grasps: block \d+, peg \d+; median of 1$"), out


# bench_peers runs in a process that cannot import pybullet, as on CI where it is not installed
NO_PYBULLET = ("import runpy, sys; sys.modules['pybullet'] = None; sys.argv = sys.argv[1:]; "
               "runpy.run_path(sys.argv[0], run_name='__main__')")
PEER_DIR = Path(os.environ.get("PYBULLET_PLANNING_DIR", "/tmp/peers/pybullet-planning"))


def test_bench_peers_without_pybullet_says_skipped_and_exits_0(env):
    out = run_script("benchmarks/bench_peers.py", "--queries", "2", env=env, code=NO_PYBULLET)
    assert out.startswith("bench_peers: skipped: pybullet not installed. Install the peer with `pip install "
                          "pybullet==3.2.7`"), out
    assert len(out.splitlines()) == 1, out


@pytest.mark.skipif(importlib.util.find_spec("pybullet") is None or not (PEER_DIR / "pybullet_tools").is_dir(),
                    reason="pybullet or the pybullet-planning checkout is not here (not project dependencies)")
def test_bench_peers_with_the_peer_prints_both_tables(env):
    out = run_script("benchmarks/bench_peers.py", "--queries", "2", "--ik-targets", "100", env=env)
    assert rows(out, r"\| planner \| success \| median ms \| p95 ms \|"), out
    assert len(rows(out, rf"\| (ours \(.*\)|pybullet-planning BiRRT) \| \d/2 \| {NUM} \| {NUM} \| \d+ \|$")) == 2, out
    assert rows(out, r"\| targets \| ours success \| ours µs/target \|"), out
    assert rows(out, r"motion vs pybullet-planning|IK vs pybullet"), out


def test_bench_motion(env):
    out = run_script("benchmarks/bench_motion.py", "--queries", "2", env=env)
    assert rows(out, r"\| query set +\| +N \| success \| median ms \| p95 ms \| val\. calls \|$"), out
    table = rows(out, rf"\| (transit (free|pillar) (right|left) \(straight [0-2]\)|linear 6 cm approach (free|pillar)) *"
                      rf"\| +2 \| +{NUM} % \| +{NUM} \| +{NUM} \| +\d+ \|$")
    assert len(table) == 6, out


def test_bench_calibration(env):
    out = run_script("benchmarks/bench_calibration.py", "--seeds", "1", "--quick", env=env)
    for title in ("Intrinsics", "Extrinsics, board on the table", "Extrinsics, hand-eye", "Reprojection check"):
        assert rows(out, rf"### {title}"), out
    assert len(rows(out, rf"\| (VGA k1=-0\.12 \| 10|demo 1280x720 \| 12) \| {NUM} \| ")) == 2, out
    assert len(rows(out, rf"\| 0 \| {NUM} \| {NUM} \| {NUM} \| {NUM} \|$")) == 1, out
    assert len(rows(out, rf"\| \w+ \| (yes|no) \| {NUM} / {NUM} \| {NUM} / {NUM} \| {NUM} \|$")) == 14, out
    # the check passes the true calibration and flags every perturbed one
    assert rows(out, rf"\| truth \| {NUM} \| {NUM} \| no \|"), out
    assert len(rows(out, rf"\| (X_WC shifted|X_WC rotated|fx \+1 %).* \| {NUM} \| {NUM} \| yes \|")) == 5, out


def test_bench_catalogue_one_case(env):
    out = run_script("benchmarks/bench_catalogue.py", "too_wide", env=env)
    assert rows(out, r"\| case \| expected \| outcome \| reason \| planning time \(s\) \|"), out
    assert rows(out, rf"\| too_wide \| infeasible \| infeasible \| b: no grasp fits the gripper.* \| {NUM} \|"), out


def test_bench_service(env):
    out = run_script("benchmarks/bench_service.py", "--quick", env=env)
    assert rows(out, rf"status round trip, idle +median {NUM} ms, p95 {NUM} ms, max {NUM} ms \(n=20\)$"), out
    assert rows(out, rf"status round trip, while planning +median {NUM} ms, .*\(n=\d+\)$"), out
    assert rows(out, r"plan job \(perceive \+ plan \+ time \+ check\) +planned, \{'perceive': "), out
    assert rows(out, rf"stop: reply / robot 'stopped' event / job result +{NUM} ms / {NUM} ms / {NUM} ms -> stopped$"), out
