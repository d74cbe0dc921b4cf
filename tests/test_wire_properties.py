"""Property tests of every JSON wire model (robot protocol, sim-only keys, cell control, service <-> worker).

Valid objects round-trip exactly (encode -> decode -> equal, as standard JSON); hostile ones (non-finite floats,
wrong JSON types, unknown keys, over-long arrays and strings, oversized payloads) are refused with the package's
typed one-line error naming the field. Marked slow (about 12 s of CPU); tests/drivers/test_wire_errors.py holds
the fast regressions.
"""

from __future__ import annotations

import json
import math
import types
from typing import Union, get_args, get_origin

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, JsonValue, ValidationError

from cell import control as c
from cell import worker_messages as wm
from cell.errors import CellError
from drivers import messages as m
from drivers.errors import DriverError
from tests.wire_strategies import ONE_OF_EACH_KIND, bounds, for_model, for_type, json_kinds, unwrap

ROBOT = [m.Violation, m.TrajectoryMsg, m.TrajectoryReply, m.GripperMsg, m.GripperReply, m.StopMsg, m.StopReply,
         m.EventMsg, m.JointStateMsg, m.JointFaultSpec, m.NudgeSpec, m.FaultMsg, m.FaultReply]
SIM = [m.SimPartsMsg, m.SimContactMsg]
CONTROL = [c.TeachRequest, c.PlanRequest, c.RunRequest, c.StopRequest, c.RunningJob, c.JobResult, c.CommandReply,
           c.StopReply, c.StatusReply, c.ControlEvent]
TO_WORKER = [wm.JobOrder, wm.StopOrder]
FROM_WORKER = [wm.WorkerReady, wm.WorkerEvent, wm.WorkerResult]


def _decoder(model):
    """(decode(bytes) -> model, the package's error type) for a wire model."""
    if model in TO_WORKER:
        return wm.decode_to_worker, CellError
    if model in FROM_WORKER:
        return wm.decode_from_worker, CellError
    if model in CONTROL:
        return (lambda b: c.decode(model, b)), CellError
    return (lambda b: m.decode(model, b)), DriverError


def _encode(obj: BaseModel) -> bytes:
    return wm.encode(obj) if type(obj) in TO_WORKER + FROM_WORKER else (c.encode(obj) if type(obj) in CONTROL
                                                                        else m.encode(obj))


pytestmark = pytest.mark.slow
ALL = ROBOT + SIM + CONTROL + TO_WORKER + FROM_WORKER
IDS = [f"{x.__module__.split('.')[-1]}.{x.__name__}" for x in ALL]
PROPS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# the spec of non-finite numbers: a trajectory sample may be NaN/inf (the check reports it with its place,
# `not_finite`); a number a report gives becomes None; every other float field refuses it
SAMPLES = {(m.TrajectoryMsg, f) for f in ("times", "positions", "velocities", "accelerations")}
REPORTED = {(m.Violation, f) for f in ("time_s", "value", "limit")}


def _no_constants(name: str):
    raise AssertionError(f"{name} in the JSON: not standard JSON")


@pytest.mark.parametrize("model", ALL, ids=IDS)
@PROPS
@given(data=st.data())
def test_valid_objects_round_trip_exactly_as_standard_json(model, data):
    obj = data.draw(for_model(model))
    payload = _encode(obj)
    decode, _ = _decoder(model)
    assert decode(payload) == obj
    assert json.loads(payload, parse_constant=_no_constants) == obj.model_dump(mode="json")


def _float_leaves(tp, value, owner=None, field=None, path=()):
    """(owner model, field, path) of every value in `value` that its declared type makes a float."""
    tp, _ = unwrap(tp)
    origin = get_origin(tp)
    if value is None or tp is JsonValue or tp is dict or origin is dict and get_args(tp)[1] is JsonValue:
        return
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        for name, f in tp.model_fields.items():
            if name in value:
                yield from _float_leaves(f.annotation, value[name], tp, name, (*path, name))
    elif origin in (Union, types.UnionType):
        for arg in get_args(tp):
            arg_tp, _ = unwrap(arg)
            if arg_tp is float and isinstance(value, float) or arg_tp is not float and arg is not type(None):
                yield from _float_leaves(arg, value, owner, field, path)
    elif tp is float:
        yield owner, field, path
    elif origin in (list, tuple):
        args = get_args(tp)
        for i, v in enumerate(value):
            yield from _float_leaves(args[0] if origin is list else args[i], v, owner, field, (*path, i))
    elif origin is dict:
        for k, v in value.items():
            yield from _float_leaves(get_args(tp)[1], v, owner, field, (*path, k))


def _set(d, path: tuple, value):
    """A copy of d with the item at path replaced."""
    if not path:
        return value
    if isinstance(d, dict):
        return {**d, path[0]: _set(d[path[0]], path[1:], value)}
    items = list(d)
    items[path[0]] = _set(items[path[0]], path[1:], value)
    return type(d)(items)


def _plain(obj: BaseModel) -> dict:
    return json.loads(_encode(obj))          # lists for tuples, as a receiver sees it


def _shown(key) -> str:
    """How an error names a key: as it is when printable, else quoted (a key must not add lines to a message)."""
    return key if isinstance(key, str) and key.isprintable() else repr(key) if isinstance(key, str) else str(key)


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text, text
    return text


@pytest.mark.parametrize("model", ALL, ids=IDS)
@PROPS
@given(data=st.data(), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_floats_are_refused_when_built_and_read_naming_the_field(model, data, bad):
    obj = data.draw(for_model(model))
    leaves = list(_float_leaves(model, _plain(obj)))
    if not leaves:
        return
    owner, field, path = data.draw(st.sampled_from(leaves))
    python, wire = _set(obj.model_dump(), path, bad), json.dumps(_set(_plain(obj), path, bad)).encode()
    decode, error = _decoder(model)                # json.dumps writes NaN and Infinity as JSON constants
    if (owner, field) in SAMPLES:
        for got in (model.model_validate(python), decode(wire)):
            value = _dig(got.model_dump(), path)
            assert math.isnan(value) if math.isnan(bad) else value == bad
    elif (owner, field) in REPORTED:
        assert _dig(model.model_validate(python).model_dump(), path) is None
        assert _dig(decode(wire).model_dump(), path) is None
    else:
        where = ".".join(_shown(p) for p in path)
        with pytest.raises(ValidationError, match="finite number") as built:
            model.model_validate(python)
        assert [e["loc"] for e in built.value.errors()] == [path]
        with pytest.raises(error) as read:
            decode(wire)
        assert where in _one_line(read.value) and "finite number" in str(read.value)


def _dig(d, path):
    for p in path:
        d = d[p]
    return d


def _is_report(tp) -> bool:
    """A free-form JSON object field (a summary, a report, event data), also when optional."""
    tp, _ = unwrap(tp)
    return any(unwrap(a)[0] == dict[str, JsonValue] for a in (get_args(tp) if get_origin(tp) in (Union, types.UnionType)
                                                              else (tp,)))


@pytest.mark.parametrize("model", ALL, ids=IDS)
@PROPS
@given(data=st.data())
def test_a_report_with_a_non_finite_number_reads_back_with_none(model, data):
    reports = [n for n, f in model.model_fields.items() if _is_report(f.annotation)]
    if not reports:
        return
    obj = data.draw(for_model(model))
    name = data.draw(st.sampled_from(reports))
    report = {"spread": math.nan, "nested": [1.0, {"x": math.inf}]}
    decode, _ = _decoder(model)
    want = {"spread": None, "nested": [1.0, {"x": None}]}
    assert getattr(model.model_validate({**obj.model_dump(), name: report}), name) == want
    assert getattr(decode(json.dumps({**_plain(obj), name: report}).encode()), name) == want


@pytest.mark.parametrize("model", ALL, ids=IDS)
@PROPS
@given(data=st.data())
def test_a_value_of_the_wrong_json_kind_is_refused_naming_the_field(model, data):
    obj = data.draw(for_model(model))
    fields = {n: json_kinds(f.annotation, f.metadata) for n, f in model.model_fields.items()}
    fields = {n: k for n, k in fields.items() if set(ONE_OF_EACH_KIND) - k}
    if not fields:
        return
    name = data.draw(st.sampled_from(sorted(fields)))
    kind = data.draw(st.sampled_from(sorted(set(ONE_OF_EACH_KIND) - fields[name])))
    decode, error = _decoder(model)
    with pytest.raises(error) as read:
        decode(json.dumps({**_plain(obj), name: ONE_OF_EACH_KIND[kind]}).encode())
    assert name in _one_line(read.value)
    with pytest.raises(ValidationError, match=name):
        model.model_validate({**obj.model_dump(), name: ONE_OF_EACH_KIND[kind]})


@pytest.mark.parametrize("model", ALL, ids=IDS)
@PROPS
@given(data=st.data(), key=st.text(min_size=1, max_size=12))
def test_an_unknown_key_is_refused_naming_it(model, data, key):
    if key in model.model_fields:
        return
    obj = data.draw(for_model(model))
    decode, error = _decoder(model)
    with pytest.raises(error) as read:
        decode(json.dumps({**_plain(obj), key: 1}).encode())
    assert _shown(key) in str(read.value) and "Extra inputs are not permitted" in _one_line(read.value)


def _capped(model):
    """(field, its bound, its item type) of every list or string field with a maximum length."""
    out = []
    for name, f in model.model_fields.items():
        tp, meta = unwrap(f.annotation, f.metadata)
        for arg in get_args(tp) if get_origin(tp) in (Union, types.UnionType) else (tp,):
            arg, arg_meta = unwrap(arg, meta)
            limit = bounds(arg_meta).get("max_length")
            if limit is not None and (arg is str or get_origin(arg) is list):
                out.append((name, limit, get_args(arg)[0] if get_origin(arg) is list else None))
    return out


CAPPED = [(model, *cap) for model in ALL for cap in _capped(model)]


@pytest.mark.parametrize("model,name,limit,item", CAPPED, ids=[f"{x[0].__name__}.{x[1]}" for x in CAPPED])
@settings(max_examples=2, deadline=None)
@given(data=st.data())
def test_an_over_long_array_or_string_is_refused_naming_the_field(model, name, limit, item, data):
    obj = data.draw(for_model(model))
    value = "x" * (limit + 1) if item is None else [data.draw(for_type(item))] * (limit + 1)
    with pytest.raises(ValidationError, match=rf"(?s){name}.*at most {limit}"):
        model.model_validate({**obj.model_dump(), name: value})


@pytest.mark.parametrize("model", [m.TrajectoryMsg, m.JointStateMsg, m.SimPartsMsg], ids=lambda x: x.__name__)
def test_an_oversized_payload_is_refused_unread(model):
    with pytest.raises(DriverError, match=f"over the limit of {m.MAX_PAYLOAD_BYTES} bytes"):
        m.decode(model, b"[" * (m.MAX_PAYLOAD_BYTES + 1))


@pytest.mark.parametrize("field,rows", [("positions", 3), ("velocities", 1)])
def test_a_trajectory_with_inconsistent_shapes_is_refused_naming_the_field(field, rows):
    d = dict(id="x", joint_names=["J0", "J1"], times=[0.0, 0.1], positions=[[0.0, 0.0]] * 2,
             velocities=[[0.0, 0.0]] * 2, accelerations=[[0.0, 0.0]] * 2)
    d[field] = [[0.0, 0.0]] * rows if rows != 1 else [[0.0], [0.0]]
    with pytest.raises(DriverError, match=field) as read:
        m.decode(m.TrajectoryMsg, json.dumps(d).encode())
    _one_line(read.value)


def test_every_wire_model_is_listed():
    """A new message class in one of the wire modules must join the lists above."""
    found = {v for mod in (m, c, wm) for v in vars(mod).values()
             if isinstance(v, type) and issubclass(v, BaseModel) and v.__module__ == mod.__name__
             and not v.__name__.startswith("_") and v is not m.VersionedMessage}
    assert found == set(ALL), found ^ set(ALL)

