"""The backends' one safe-stop rule (drivers.backends.base.SafeStop), against a hand-derived jerk-limited stop."""

import math

import numpy as np
import pytest

from drivers.backends.base import SafeStop
from drivers.limits import JointBounds, RobotLimits

# one joint at 0.2 rad/s, no acceleration; |a| <= 2 rad/s^2, |jerk| <= 10 rad/s^3. Since v < a_max^2 / jerk (0.4),
# the fastest stop never reaches a_max: jerk -J for T/2, then +J for T/2, with v = J (T/2)^2, so T = 2 sqrt(v/J);
# the velocity curve is symmetric about T/2, so the distance is v T / 2
V, J = 0.2, 10.0
T = 2 * math.sqrt(V / J)
LIMITS = RobotLimits((JointBounds("J0", -3.0, 3.0, 1.0, 2.0, J),))
REF = [np.array([0.5]), np.array([0.0]), np.array([0.0])]     # [q, v (claimed: at rest), a]


def test_nothing_moving_needs_no_stop():
    stop = SafeStop(LIMITS)
    assert stop.begin(False, REF, lambda: np.array([V]), "stopped", "idle") == 0.0 and not stop.active


def test_the_stop_uses_the_velocity_the_backend_gives_not_the_claimed_one_and_ends_once_at_rest():
    stop = SafeStop(LIMITS)
    assert stop.begin(True, REF, lambda: np.array([V]), "fault", "first") == pytest.approx(T, rel=1e-6)
    dt, ends, ref = 0.002, [], None
    for _ in range(int(T / dt) + 10):
        if not stop.active:
            break
        ref, end = stop.advance(dt)
        ends += [end] if end is not None else []
    assert ends == [("fault", "first")] and not stop.active
    assert ref[1][0] == pytest.approx(0.0, abs=1e-9) and ref[0][0] == pytest.approx(0.5 + V * T / 2, abs=1e-6)


def test_the_first_stop_wins_and_a_second_call_gives_the_time_left():
    stop = SafeStop(LIMITS)
    stop.begin(True, REF, lambda: np.array([V]), "stopped", "first")
    stop.advance(0.05)
    assert stop.begin(True, REF, lambda: np.array([0.9]), "fault", "second") == pytest.approx(T - 0.05, rel=1e-6)
    assert stop.end == ("stopped", "first")
