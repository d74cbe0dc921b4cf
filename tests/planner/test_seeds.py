"""Distinct planner seeds give distinct OMPL runs (OMPL itself maps a seed of 0 to 1)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from planner.errors import PlannerError
from planner.motion import ompl_rng_seed

_DRAWS = """
from ompl import util as ou
from planner.motion import configure_ompl
configure_ompl({seed})
r = ou.RNG()
print([round(r.uniform01(), 9) for _ in range(4)])
"""


def _draws(seed: int) -> str:
    out = subprocess.run([sys.executable, "-c", _DRAWS.format(seed=seed)], capture_output=True, text=True,
                         timeout=120, env={**os.environ}, check=True)
    return out.stdout.strip()


@pytest.mark.slow
def test_seed_zero_and_one_give_different_ompl_streams():
    assert _draws(0) != _draws(1)


def test_negative_seed_is_refused_with_the_valid_range():
    with pytest.raises(PlannerError, match="integer >= 0"):
        ompl_rng_seed(-1)
