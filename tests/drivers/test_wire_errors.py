"""Regressions: a non-finite float in a wire message is refused when built; a hostile key cannot add lines."""

import math

import pytest
from pydantic import ValidationError

from cell import control as c
from cell import worker_messages as wm
from cell.errors import CellError
from drivers import messages as m
from drivers.errors import DriverError

NON_FINITE = [math.nan, math.inf, -math.inf]

# (model, the other fields it needs, the float field under test)
CASES = [
    (m.EventMsg, {"kind": "done"}, "duration_s"),
    (m.EventMsg, {"kind": "progress"}, "t_s"),
    (m.TrajectoryReply, {"status": "accepted"}, "duration_s"),
    (m.StopReply, {"ok": True}, "stop_duration_s"),
    (m.JointStateMsg, {"stamp_ns": 1, "names": ["J0"], "velocities": [0.0]}, "positions"),
    (m.SimPartsMsg, {"stamp_ns": 1, "poses": {}}, "sim_time_s"),
    (m.SimContactMsg, {"kind": "begin", "a": "peg", "b": "table", "stamp_ns": 1}, "t_s"),
]


@pytest.mark.parametrize("value", NON_FINITE, ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("model,others,field", CASES, ids=[f"{c[0].__name__}.{c[2]}" for c in CASES])
def test_a_non_finite_float_is_refused_when_built_naming_the_field(model, others, field, value):
    bad = [value] if field == "positions" else value
    with pytest.raises(ValidationError, match=rf"(?s){field}.*finite number"):
        model(**others, **{field: bad})


def test_inf_duration_no_longer_turns_into_null_on_the_wire():
    """The defect: EventMsg(duration_s=inf) was built, sent as `null`, and only refused by the receiver."""
    with pytest.raises(ValidationError, match="duration_s"):
        m.encode(m.EventMsg(kind="done", duration_s=math.inf))


@pytest.mark.parametrize("decode,error", [(lambda b: m.decode(m.GripperMsg, b), DriverError),
                                          (lambda b: c.decode(c.TeachRequest, b), CellError),
                                          (wm.decode_to_worker, CellError)], ids=["robot", "control", "worker"])
def test_an_unknown_key_with_a_newline_gives_a_one_line_error(decode, error):
    payload = b'{"type": "stop", "arm": "left", "command": "open", "a\\nFORGED LINE": 1}'
    with pytest.raises(error, match="Extra inputs") as read:
        decode(payload)
    assert "\n" not in str(read.value) and "'a\\nFORGED LINE'" in str(read.value)
