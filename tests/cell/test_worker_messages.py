"""The service↔worker messages: typed JSON frames, the step count as data, failures classified by exception type."""

from __future__ import annotations

import socket
from multiprocessing.connection import Connection

import pytest

from cell import worker_messages as wm
from cell.errors import CellError
from cell.service_worker import _Reporter, failure
from planner.errors import PlannerError


@pytest.fixture()
def pair():
    a, b = socket.socketpair()
    ends = Connection(a.detach()), Connection(b.detach())
    yield ends
    for e in ends:
        e.close()


def test_an_executor_step_is_a_progress_event_from_its_data_not_its_text(pair):
    worker_end, service_end = pair
    _Reporter(worker_end).workflow_event("gripper", "closing the right hand", {"step": 2, "steps": 5, "arm": "right"})
    msg = wm.decode_from_worker(service_end.recv_bytes())
    assert isinstance(msg, wm.WorkerEvent)
    assert (msg.kind, msg.stage, msg.step, msg.steps, msg.data) == ("progress", "gripper", 3, 5, {"arm": "right"})


def test_an_abort_of_the_executor_is_a_stage_event(pair):
    worker_end, service_end = pair
    _Reporter(worker_end).workflow_event("execute", "step 2/5 stopped: fault", {"step": 1, "status": "fault"})
    msg = wm.decode_from_worker(service_end.recv_bytes())
    assert (msg.kind, msg.step, msg.data) == ("stage", None, {"step": 1, "status": "fault"})


def test_job_and_stop_orders_round_trip(pair):
    service_end, worker_end = pair
    order = wm.JobOrder(job_id="j1", command="plan", request={"scene": None}, run_log="/tmp/x.mcap", time_factor=None)
    service_end.send_bytes(wm.encode(order))
    service_end.send_bytes(wm.encode(wm.StopOrder(reason="operator")))
    assert wm.decode_to_worker(worker_end.recv_bytes()) == order
    assert wm.decode_to_worker(worker_end.recv_bytes()) == wm.StopOrder(reason="operator")


def test_a_frame_that_is_no_message_is_a_typed_error():
    with pytest.raises(CellError, match="bad message from the worker"):
        wm.decode_from_worker(b'{"type": "result", "status": "great"}')
    with pytest.raises(CellError, match="bad message to the worker"):
        wm.decode_to_worker(b"\x80\x04K\x01.")          # a pickle is not accepted


class NoSolution(PlannerError):
    """A typed planner error whose name does not end in Error."""


class FakeError(Exception):
    """A bug that merely looks like one of ours by its name and module."""


FakeError.__module__ = "cell.fake"


def test_failures_are_classified_by_type_not_by_name():
    assert failure("plan", NoSolution("no grasp reaches the goal")).status == "failed"
    assert failure("plan", FakeError("boom")).status == "error"
    res = failure("run", CellError("part peg not found"))
    assert (res.status, res.stage, res.message) == ("failed", "run", "CellError: part peg not found")
