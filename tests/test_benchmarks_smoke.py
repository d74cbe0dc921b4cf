"""Every benchmark (benchmarks/*.py) runs as a process at a tiny size and prints its table: the header and the
rows it promises, with the numbers in them. The sizes are smoke sizes; the figures themselves mean nothing here."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.smoke_run import REPO, rows, run_script, script_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]
NUM = r"-?[\d,]+(\.\d+)?"


def test_benchmarks_and_scripts_open_zenoh_only_through_the_config_helper_on_loopback():
    for path in sorted([*(REPO / "benchmarks").glob("*.py"), *(REPO / "scripts").glob("*.py")]):
        text = path.read_text()
        assert not re.search(r"zenoh\.(open|Config)\(", text), f"{path.name}: use drivers/zenoh_config.py"
        for endpoint in re.findall(r"(?:tcp|udp|quic|tls)/[^\s\"':]+", text):
            assert endpoint in ("tcp/127.0.0.1", "tcp/cap"), f"{path.name}: endpoint {endpoint}"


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
    table = rows(out, rf"\| (transit (free|pillar) (right|left) \(straight [0-2]\)|linear 6 cm approach (free|pillar))"
                      rf" *\| +2 \| +{NUM} % \| +{NUM} \| +{NUM} \| +\d+ \|$")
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
    assert rows(out, r"plan job \(perceive \+ plan \+ time \+ check\) +\w+, \{'perceive': "), out
    stop = rf"{NUM} ms / {NUM} ms / {NUM} ms -> stopped$"
    assert rows(out, rf"stop: reply / robot 'stopped' event / job result +{stop}"), out


def test_bench_service_without_replies_fails_in_one_line_and_exits(env):
    """A control query that gets no reply is a one-line error (exit 1), and the process exits: its zenoh session
    is closed on the way out (an open one kept the interpreter waiting for zenoh's callback threads)."""
    proc = subprocess.run([sys.executable, "benchmarks/bench_service.py", "--quick", "--ask-timeout", "0.0001"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    # the first query whose reply misses 0.1 ms: usually the status, sometimes a later one (a fast local reply)
    assert re.fullmatch(r"bench_service: error: no reply on cell/demo/control/\w+ within 0\.0001 s "
                        r"\(error replies: \['Timeout'\]\)", proc.stderr.strip().splitlines()[-1]), proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr


def test_bench_drivers(env):
    out = run_script("benchmarks/bench_drivers.py", "--quick", env=env)
    assert rows(out, r"measurement +value \(ms unless noted\)$"), out
    stat = rf"median +{NUM} +p95 +{NUM} +max +{NUM} +\(n=\d+\)"
    for name in (r"execute -> accepted reply", r"stop query round trip \(idle\)", r"state inter-arrival \(ms\)",
                 r"stop command -> state leaves the plan", r"stop command -> velocity peak",
                 r"dead bridge detected: SIGKILL", r"dead bridge detected: SIGSTOP"):
        assert rows(out, rf"{name}.* +{stat}"), (name, out)
    assert rows(out, rf"state rate \(Hz, 3 s window, 200 Hz nominal\) +{NUM}$"), out


def test_bench_grasps(env):
    out = run_script("benchmarks/bench_grasps.py", "--repeats", "1", env=env)
    assert rows(out, r"part +faces +placements +place ms +grasps +width mm +cold ms +cached ms$"), out
    assert len(rows(out, rf"(block|peg) +\d+ +[1-9]\d* +{NUM} +[1-9]\d* +{NUM}-{NUM} +{NUM} +{NUM}$")) == 2, out
    assert rows(out, r"settings: mu=.*; median of 1$"), out


def test_bench_perception(env):
    out = run_script("benchmarks/bench_perception.py", "--quick", "--scenes", "1", "--frames", "1", env=env)
    assert rows(out, r"1 scenes x 2 frames x 2 parts per row"), out
    assert rows(out, r"\| camera \| dist \| time/frame median \(p95\) \|"), out
    assert len(rows(out, rf"\| (640x480 f500|1280x720 f1000) \| 0\.[69] m \| {NUM} ms \({NUM}\) \| ")) == 4, out
    assert rows(out, rf"teach \(tests/data/teach\.mcap, 1280x720\): X_AB error {NUM} mm / {NUM} deg"), out
    assert rows(out, r"robustness: 1 scenes x 1 frames per condition"), out
    assert rows(out, r"\| condition \| part \| found \|"), out
    assert rows(out, rf"CPU time per frame \(ms, median / p95\): detect {NUM} / {NUM}, estimate"), out


def test_bench_replan(env):
    out = run_script("benchmarks/bench_replan.py", "--queries", "1", env=env)
    # the planner's time limit is wall clock: on a loaded machine a plan may time out, which the table reports
    assert rows(out, rf"first plan \(fills the session\): {NUM} s, \w+$"), out
    assert rows(out, r"\| # \| moved \| status \| planner s \| CPU s \|"), out
    assert len(rows(out, rf"\| 0 \| (block|peg) \| \w+ \|( {NUM} \|){{5}} \d+ \|$")) == 1, out
    assert rows(out, rf"warm re-plan: median {NUM} s"), out


def test_bench_runlog_storyboard(env):
    out = run_script("benchmarks/bench_runlog_storyboard.py", "--repeats", "1", env=env)
    assert rows(out, r"\| measure +\| +value \|$"), out
    table = rows(out, rf"\| .+ +\| +{NUM} \|$")
    assert len(table) >= 8 and any("storyboard" in line for line in table), out
    assert any("runlog write" in line for line in table), out


def test_bench_sim_one_case(env):
    out = run_script("benchmarks/bench_sim.py", "--demo-only", "--cases", "1", env=env)
    assert rows(out, r"case +\| planned \| outcome +\| physically assembled"), out
    (demo,) = rows(out, r"demo +\| (yes|no) +\|")      # the run row (the model-generation table has a demo row too)
    assert " | error:" not in demo and demo.split("|")[1].strip() in ("yes", "no"), out


def test_fuzz_robot_side(env):
    out = run_script("benchmarks/fuzz_robot_side.py", "--cases", "7", "--flood-rounds", "1", env=env)
    assert rows(out, r"fuzz: [7-9] cases in \d+ s \(seed 0\)$"), out
    assert rows(out, r"kind +cases +accepted +typed +traceback +hang$"), out
    kinds = rows(out, r"(trajectory|stop/gripper/fault|control|cell file|plan file|mcap|bridge wire) +[1-9]\d* ")
    assert len(kinds) == 7, out   # every kind of hostile input got at least one case
    assert rows(out, r"total +[7-9] +\d+ +\d+ +0 +0$"), out
    assert rows(out, r"flood +stops +first ms +median ms +p95 ms +max ms +failed +flood gets +answered$"), out
    assert rows(out, rf"none +1 +{NUM} +{NUM} +{NUM} +{NUM} +0 +0 +0$"), out
    floods = rows(out, rf"(20k unknown joints|400k schema errors|4 MiB junk|32 MiB \(over the cap\)) +1 +{NUM} "
                       rf"+{NUM} +{NUM} +{NUM} +0 +[1-9]\d* +\d+$")
    assert len(floods) == 4, out   # every flood kind: one answered stop while its peer process sent gets


def test_bench_sequence(env):
    out = run_script("benchmarks/bench_sequence.py", "--runs", "1", "--cases", "3", env=env)
    assert rows(out, r"case +parts +orders tried +steps +planning s +s/step +level s +step times s; order$"), out
    table = rows(out, rf"(two-part search|sequence, [23] parts) +[23] +[1-9]\d* +[1-9]\d* +{NUM} +{NUM} +{NUM}  \[")
    assert len(table) == 3, out
    assert table[2].endswith("; plate spacer pin"), out   # the spacer must go on before the pin


def test_bench_planner(env):
    out = run_script("benchmarks/bench_planner.py", "--runs", "1", "--rounds", "1", env=env)
    assert rows(out, r"\| cell \| status \| base \| regrasps \| hand-overs \| load s \|"), out
    assert len(rows(out, r"\| (demo|demo_peg_first|demo_handover) \| \w+ \| ")) == 3, out
    assert rows(out, r"targets \(demo\): cold_s < 3: (ok|MISSED)"), out
    assert rows(out, r"\| cell \| warm median s \| warm min s \| warm max s \| motion queries \|"), out
    assert len(rows(out, rf"\| (demo|demo_peg_first|demo_handover) \|( {NUM} \|){{3}} \d+ \| {NUM} \|$")) == 3, out
    assert rows(out, rf"hand-over variant / demo \(median of per-run( / per-round)? ratios\): cold_s {NUM}"), out


def test_run_all_cheap_groups(env):
    """run_all's table with the groups that do not re-run another benchmark's long measurement."""
    out = run_script("benchmarks/run_all.py", "--quick", "--skip",
                     "startup,planner,replan,perception,sim,sim_catalogue,peers", env=env)
    assert rows(out, rf"load: {NUM} at the start, {NUM} at the end \(1-min average\), \d+ cores$"), out
    assert rows(out, r"\| figure +\| measured \| target \| status \|$"), out
    table = rows(out, r"\| (?!figure)(?!-)")
    assert all(line.rstrip().endswith(("| ok |", "| MISSED |")) for line in table), out
    names = [line.split("|")[1].strip() for line in table]
    for start in ("collision check", "batched IK", "toppra per segment", "timing a whole demo-like plan", "storyboard"):
        assert sum(n.startswith(start) for n in names) == 1, (start, out)
    assert len(table) == 5, out
