"""Fault switches are one optional backend interface: the mock and the sim share it, the Nextage backend has none."""

from __future__ import annotations

import pytest

from drivers.backends.faults import FaultSwitches
from drivers.backends.mock import MockBackend
from drivers.backends.nextage import NextageBackend
from drivers.backends.sim.backend import SimBackend
from drivers.errors import DriverError
from drivers.messages import FaultMsg, JointFaultSpec


def test_the_test_backends_share_one_fault_interface_and_the_robot_has_none():
    assert issubclass(MockBackend, FaultSwitches) and issubclass(SimBackend, FaultSwitches)
    assert not issubclass(NextageBackend, FaultSwitches)
    for name in ("set_faults", "active_faults", "consume_rejection", "command_delay_s", "feedback_ok"):
        assert getattr(SimBackend, name) is getattr(MockBackend, name) is getattr(FaultSwitches, name)


def test_mock_switches_set_clear_and_reject_once(limits):
    be = MockBackend(limits)
    assert be.feedback_ok and be.command_delay_s == 0.0 and be.consume_rejection() is None
    assert be.set_faults(FaultMsg(reject_next=True, delay_s=0.2, drop_state=True)) == {
        "reject_next": True, "delay_s": 0.2, "drop_state": True}
    assert not be.feedback_ok and be.command_delay_s == 0.2
    assert "mock robot refuses" in be.consume_rejection()
    assert be.consume_rejection() is None                     # one shot
    assert be.set_faults(FaultMsg(clear=True)) == {}
    assert be.feedback_ok


def test_mock_refuses_switches_it_does_not_have(limits):
    be = MockBackend(limits)
    with pytest.raises(DriverError, match="need parts and physics"):
        be.set_faults(FaultMsg(friction=0.1))
    with pytest.raises(DriverError, match="joint_fault joint 'ELBOW' is unknown"):
        be.set_faults(FaultMsg(joint_fault=JointFaultSpec(joint="ELBOW", at_fraction=0.5)))
    assert be.active_faults() == {}
