"""Hypothesis strategies for the pydantic wire models, read from each field's declared type and bounds.

Only the declarations are read (types, Literal values, ge/gt/le/lt, min/max length): the values are made here,
not by the models' validators or serialisers, so a round trip through those is a real check.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import annotated_types as at
from hypothesis import strategies as st
from pydantic import BaseModel, JsonValue
from pydantic.fields import FieldInfo

from drivers.messages import TrajectoryMsg

MAX_ITEMS = 4            # list and dict sizes drawn (bounds above this are tested by the hostile cases)
MAX_TEXT = 12
INT64 = 2**63 - 1

finite_floats = st.floats(allow_nan=False, allow_infinity=False)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-INT64, INT64) | finite_floats | st.text(max_size=MAX_TEXT),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=MAX_TEXT), inner, max_size=3),
    max_leaves=8)


def bounds(meta) -> dict[str, Any]:
    """ge/gt/le/lt/min_length/max_length of a field's metadata (FieldInfo inside Annotated included)."""
    out: dict[str, Any] = {}
    for x in meta:
        if isinstance(x, FieldInfo):
            out.update(bounds(x.metadata))
        elif isinstance(x, (at.Ge, at.Gt, at.Le, at.Lt, at.MinLen, at.MaxLen)):
            out.update(dataclasses.asdict(x))
    return out


def unwrap(tp, meta=()) -> tuple[Any, tuple]:
    """(bare type, metadata) of a possibly Annotated type."""
    while get_origin(tp) is Annotated:
        args = get_args(tp)
        tp, meta = args[0], (*meta, *args[1:])
    return tp, tuple(meta)


def for_type(tp, meta=()) -> st.SearchStrategy:
    """Valid values of one declared type."""
    tp, meta = unwrap(tp, meta)
    b = bounds(meta)
    origin = get_origin(tp)
    if tp is JsonValue:
        return json_values
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return for_model(tp)
    if origin in (Union, types.UnionType):
        return st.one_of([st.none() if a is type(None) else for_type(a, meta) for a in get_args(tp)])
    if origin is Literal:
        return st.sampled_from(get_args(tp))
    if tp is type(None):
        return st.none()
    if tp is bool:
        return st.booleans()
    if tp is int:
        lo = b.get("ge", b["gt"] + 1 if "gt" in b else -INT64)
        hi = b.get("le", b["lt"] - 1 if "lt" in b else INT64)
        return st.integers(lo, hi)
    if tp is float:
        return st.floats(min_value=b.get("ge", b.get("gt")), max_value=b.get("le", b.get("lt")),
                         exclude_min="gt" in b, exclude_max="lt" in b, allow_nan=False, allow_infinity=False)
    if tp is str:
        lo = b.get("min_length", 0)
        return st.text(min_size=lo, max_size=max(lo, min(b.get("max_length", MAX_TEXT), MAX_TEXT)))
    if origin is list:
        (item,) = get_args(tp)
        lo = b.get("min_length", 0)
        return st.lists(for_type(item), min_size=lo, max_size=max(lo, min(b.get("max_length", MAX_ITEMS), MAX_ITEMS)))
    if origin is tuple:
        return st.tuples(*(for_type(a) for a in get_args(tp)))
    if origin is dict:
        key, value = get_args(tp)
        return st.dictionaries(for_type(key), for_type(value), max_size=MAX_ITEMS)
    if tp is dict:
        return st.dictionaries(st.text(max_size=MAX_TEXT), json_values, max_size=MAX_ITEMS)
    raise TypeError(f"no strategy for {tp!r}")


_MISSING = object()
CUSTOM: dict[type, st.SearchStrategy] = {}      # models whose fields constrain each other


def for_model(model: type[BaseModel], skip: tuple[str, ...] = ("version",)) -> st.SearchStrategy:
    """Valid instances of a model; optional fields are sometimes left at their default."""
    if model in CUSTOM:
        return CUSTOM[model]
    fields = {}
    for name, f in model.model_fields.items():
        if name in skip:
            continue
        value = for_type(f.annotation, f.metadata)
        fields[name] = value if f.is_required() else st.one_of(st.just(_MISSING), value)
    return st.fixed_dictionaries(fields).map(
        lambda d: model(**{k: v for k, v in d.items() if v is not _MISSING}))


def json_kinds(tp, meta=()) -> set[str]:
    """The JSON kinds a declared type accepts: null, boolean, integer, number, string, array, object."""
    tp, meta = unwrap(tp, meta)
    origin = get_origin(tp)
    if tp is JsonValue or tp is Any:
        return {"null", "boolean", "integer", "number", "string", "array", "object"}
    if origin in (Union, types.UnionType):
        return set().union(*(json_kinds(a) for a in get_args(tp)))
    if origin is Literal:
        return {{str: "string", int: "integer", bool: "boolean"}[type(a)] for a in get_args(tp)}
    if tp is type(None):
        return {"null"}
    if tp is bool:
        return {"boolean"}
    if tp is int:
        return {"integer"}
    if tp is float:
        return {"integer", "number"}
    if tp is str:
        return {"string"}
    if origin in (list, tuple):
        return {"array"}
    if tp is dict or origin is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
        return {"object"}
    raise TypeError(f"no JSON kind for {tp!r}")


ONE_OF_EACH_KIND = {"null": None, "boolean": True, "integer": 7, "number": 0.5, "string": "x", "array": [1],
                    "object": {"k": 1}}


@st.composite
def trajectory_msgs(draw) -> "TrajectoryMsg":
    """TrajectoryMsg with consistent shapes: one time per sample, one value per joint in every row."""
    n, j = draw(st.integers(2, 6)), draw(st.integers(1, 4))
    rows = st.lists(st.lists(finite_floats, min_size=j, max_size=j), min_size=n, max_size=n)
    return TrajectoryMsg(id=draw(st.text(min_size=1, max_size=MAX_TEXT)),
                         joint_names=draw(st.lists(st.text(max_size=MAX_TEXT), min_size=j, max_size=j)),
                         times=draw(st.lists(finite_floats, min_size=n, max_size=n)),
                         positions=draw(rows), velocities=draw(rows), accelerations=draw(rows),
                         client_token=draw(st.none() | st.text(max_size=MAX_TEXT)))


CUSTOM[TrajectoryMsg] = trajectory_msgs()
