"""Fixtures of the perception tests."""

import pytest

from tests.perception.replay import Demo


@pytest.fixture(scope="session")
def demo() -> Demo:
    return Demo()
