"""Fixtures of the perception tests."""

import pytest

from planner.collision import overlap_test
from tests.perception.replay import Demo, fcl_overlap_test


@pytest.fixture(scope="session")
def demo() -> Demo:
    return Demo()


@pytest.fixture(params=["coal", "fcl"])
def overlap(request):
    """The overlap test teach's contact refinement is given: the planner's (coal) or python-fcl's."""
    return overlap_test if request.param == "coal" else fcl_overlap_test
