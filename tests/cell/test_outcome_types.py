"""Run outcomes, step kinds and step statuses are enums where they cross modules; their JSON forms stay strings."""

from __future__ import annotations

import json

import pytest

from cell.execute import RunReport, RunStatus, StepKind, StepRecord
from cell.workflow import Outcome, RunOutcome
from drivers.base import ExecutionStatus


def test_an_outcome_is_an_enum_and_its_dict_a_plain_string():
    out = RunOutcome("planned", "check", "planned and checked (dry run)")
    assert out.status is Outcome.PLANNED and out.ok
    assert json.loads(json.dumps(out.to_dict()))["status"] == "planned"
    assert not RunOutcome(Outcome.REFUSED, "plan", "no").ok


def test_every_status_the_executor_and_the_closed_loop_end_with_is_an_outcome():
    from cell.execute import RunStatus

    for status in [s.value for s in RunStatus] + ["failed", "slipped", "assembled", "assembled_out_of_tolerance"]:
        assert RunOutcome(status, "execute", "").status.value == status


def test_an_unknown_outcome_is_refused():
    with pytest.raises(ValueError, match="'finished'"):
        RunOutcome("finished", "execute", "")


def test_step_records_carry_enums_and_serialize_as_strings():
    step = StepRecord(0, "gripper", "right close", "done", "closed", 0.5)
    assert step.kind is StepKind.GRIPPER and step.status is ExecutionStatus.DONE
    report = RunReport(RunStatus.DONE, "executed 1 steps", [step])
    d = json.loads(json.dumps(report.to_dict()))
    assert d["steps"] == [{"index": 0, "kind": "gripper", "name": "right close", "status": "done",
                           "message": "closed", "elapsed_s": 0.5}]
