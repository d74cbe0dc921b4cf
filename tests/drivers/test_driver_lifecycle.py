"""The backend lifecycle: opened = inactive (state readable, commands refused), activated by the bridge once it
serves, deactivated first when the bridge closes."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.backends.mock import MockBackend
from drivers.bridge import Bridge, BridgeConfig
from drivers.client import ZenohRobotDriver
from drivers.errors import DriverError, TrajectoryRejected


def test_an_opened_backend_is_inactive_until_activated(limits, h):
    be = MockBackend(limits, initial_q=h.INIT_Q)
    be.open()
    try:
        assert not be.active and np.allclose(be.state().q, h.INIT_Q)        # state readable
        with pytest.raises(DriverError, match="gripper right close refused: the robot backend is inactive"):
            be.require_active("gripper right close")
        be.activate()
        be.require_active("gripper right close")
        be.deactivate()
        assert not be.active
    finally:
        be.close()


@pytest.mark.slow
def test_an_inactive_backend_behind_the_bridge_publishes_state_and_refuses_commands(limits, h):
    port = h.free_port()
    be = MockBackend(limits, initial_q=h.INIT_Q, time_factor=10.0)
    with Bridge(BridgeConfig(cell_id="life", listen=[f"tcp/127.0.0.1:{port}"]), limits, be):
        assert be.active                                       # the bridge activates it once it serves
        with ZenohRobotDriver("life", connect=[f"tcp/127.0.0.1:{port}"]) as drv:
            be.deactivate()
            st = drv.state()
            q1 = st.positions.copy()
            q1[h.NAMES.index("HEAD_JOINT0")] += 0.1
            with pytest.raises(TrajectoryRejected) as rejected:
                drv.execute(h.min_jerk(st.positions, q1, 0.5), timeout_s=3.0)
            assert [v.kind for v in rejected.value.violations] == ["inactive"]
            with pytest.raises(DriverError, match="inactive"):
                drv.gripper("right", "close")
            assert h.wait_until(lambda: drv.state().stamp_ns > st.stamp_ns, 2.0)   # still published
            be.activate()
            assert drv.execute(h.min_jerk(drv.state().positions, q1, 0.5), timeout_s=3.0).ok
    assert not be.active


@pytest.mark.slow
def test_the_bridge_has_all_its_state_from_construction_and_closes_unstarted(limits, h):
    port = h.free_port()
    bridge = Bridge(BridgeConfig(cell_id="attrs", listen=[f"tcp/127.0.0.1:{port}"]), limits, MockBackend(limits))
    before = set(vars(bridge))
    with bridge:
        assert set(vars(bridge)) == before, f"set only by start(): {sorted(set(vars(bridge)) - before)}"
    Bridge(BridgeConfig(cell_id="attrs", listen=[f"tcp/127.0.0.1:{port}"]), limits, MockBackend(limits)).close()


def test_the_bridge_warms_its_stop_path_before_it_serves(limits, h, monkeypatch):
    """The first stop after a start must not pay ruckig's first-call cost: start() plans one stop itself, with
    the robot's own limits, before it serves."""
    import drivers.bridge as bridge_module
    from drivers.motion import plan_stop

    calls = []

    def spy(*args, **kwargs):
        calls.append(args)
        return plan_stop(*args, **kwargs)

    monkeypatch.setattr(bridge_module, "plan_stop", spy)
    be = MockBackend(limits, initial_q=h.INIT_Q)
    bridge = Bridge(BridgeConfig(cell_id="warm", listen=[f"tcp/127.0.0.1:{h.free_port()}"]), limits, be)
    assert calls == []
    with bridge:
        assert len(calls) == 1
        q, v, _a, vmax, amax, jmax, lower, upper = calls[0]
        assert np.all(v != 0) and np.all((lower <= q) & (q <= upper))       # a real stop, inside the limits
        for got, want in ((vmax, limits.velocity), (amax, limits.acceleration), (jmax, limits.jerk)):
            np.testing.assert_array_equal(got, want)
