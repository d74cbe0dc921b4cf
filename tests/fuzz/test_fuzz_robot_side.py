"""Fuzzing the robot side: mutated messages, cell files, plan files and damaged recordings give typed refusals.

Each test draws seeded inputs (tests/fuzz/mutations.py) and asserts the oracle's verdict is "ok" or "typed":
any other exception is a traceback the user would have seen. benchmarks/fuzz_robot_side.py runs the same
generators for thousands of cases and counts hangs too.
"""

from __future__ import annotations

import json
import random
import time

import pytest
import zenoh
from hypothesis import HealthCheck, example, given, settings, strategies as st
from mutations import (CONTROL_DOCS, SMALL_DOCS, damage_bytes, damaged_mcap, mcap_seed_bytes, mutate_json,
                       small_payload, trajectory_payload)

from drivers.zenoh_config import loopback_config

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SEEDS = st.integers(0, 2**32 - 1)


@FAST
@given(seed=SEEDS)
def test_trajectory_messages(oracles, seed):
    assert oracles.trajectory(trajectory_payload(random.Random(seed))) in ("ok", "typed")


@FAST
@given(seed=SEEDS, name=st.sampled_from(sorted(SMALL_DOCS)))
def test_stop_gripper_fault_messages(oracles, seed, name):
    assert oracles.small(name, small_payload(random.Random(seed), SMALL_DOCS[name])) in ("ok", "typed")


@FAST
@given(seed=SEEDS, name=st.sampled_from(sorted(CONTROL_DOCS)))
def test_control_requests(oracles, seed, name):
    assert oracles.control(name, small_payload(random.Random(seed), CONTROL_DOCS[name])) in ("ok", "typed")


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=SEEDS)
def test_cell_file_mutations(oracles, seed):
    rng = random.Random(seed)
    doc = mutate_json(oracles.cell_doc, rng, rng.randint(1, 4))
    assert oracles.cell_file(doc) in ("ok", "typed")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=SEEDS)
def test_plan_file_mutations(oracles, seed):
    rng = random.Random(seed)
    text = json.dumps(mutate_json(oracles.plan_doc, rng, rng.randint(1, 4)))
    if rng.random() < 0.3:
        text = damage_bytes(text.encode(), rng)
    assert oracles.plan_file(text) in ("ok", "typed")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=SEEDS)
@example(seed=7953)   # a channel naming a schema the file lacks: once a KeyError out of the reader
def test_damaged_recordings(oracles, seed):
    assert oracles.mcap(damaged_mcap(_MCAP, random.Random(seed))) in ("ok", "typed")


_MCAP = mcap_seed_bytes()


@pytest.mark.slow
def test_the_bridge_answers_every_fuzzed_query_and_survives(bridge):
    endpoint, proc = bridge
    s = zenoh.open(loopback_config([], [endpoint]))
    root = "cell/fuzz/robot"
    rng = random.Random(1234)
    unanswered = []
    try:
        t_end = time.monotonic() + 30
        for i in range(150):
            if time.monotonic() > t_end:
                break
            key, payload = [(f"{root}/trajectory", lambda: trajectory_payload(rng)),
                            (f"{root}/gripper", lambda: small_payload(rng, SMALL_DOCS["GripperMsg"])),
                            (f"{root}/stop", lambda: small_payload(rng, SMALL_DOCS["StopMsg"])),
                            (f"{root}/fault", lambda: small_payload(rng, SMALL_DOCS["FaultMsg"]))][i % 4]
            replies = list(s.get(key, payload=payload(), timeout=5.0))
            if not any(r.ok is not None for r in replies):
                unanswered.append((i, key))
        stop = list(s.get(f"{root}/stop", payload=b'{"version": 1}', timeout=2.0))
        assert json.loads(stop[0].ok.payload.to_bytes())["ok"] is True         # still serving
    finally:
        s.close()
    assert proc.poll() is None and unanswered == []
