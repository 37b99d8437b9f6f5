"""The rules of Foxglove's JSON-schema parser, and the schemas nvsc writes against them."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from nvsc.foxglove import derived_schema, json_problem, schema_problems, without_nulls
from nvsc.mcaplog import METRICS_SCHEMA, SCHEMAS


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_declared_schema_parses(name: str) -> None:
    assert schema_problems(SCHEMAS[name], name) == []


@pytest.mark.parametrize(
    ("schema", "problem"),
    [
        (_obj(u={"type": ["number", "null"]}), 'T.u: unsupported type ["number", "null"]'),
        (_obj(u={"type": "null"}), 'T.u: unsupported type "null"'),
        (_obj(u={"description": "no type"}), "T.u: unsupported type null"),
        (_obj(u={"type": "array", "items": {"type": "array", "items": {"type": "number"}}}),
         'T.u: unsupported array item type "array"'),
        (_obj(u={"type": "array"}), "T.u: unsupported array item type null"),
        (_obj(u=_obj(v={"type": ["string", "null"]})), 'T.u.v: unsupported type ["string", "null"]'),
        (_obj(u={"type": "array", "items": _obj(v={"type": "null"})}), 'T.u.v: unsupported type "null"'),
        (_obj(u={"type": "string", "contentEncoding": "base32"}),
         "T.u: unsupported contentEncoding 'base32'"),
        (_obj(u={"oneOf": [{"const": "a"}]}), "T.u: oneOf alternatives must have number values"),
        ({"type": "array", "items": {"type": "number"}}, 'T: expected "type": "object", got "array"'),
    ],
)  # fmt: skip
def test_what_the_parser_throws_on(schema: dict[str, Any], problem: str) -> None:
    assert schema_problems(schema, "T") == [problem]


def test_what_the_parser_takes() -> None:
    ok = _obj(b={"type": "boolean"}, s={"type": "string", "contentEncoding": "base64"},
              i={"type": "integer"}, n={"type": "number"}, o=_obj(x={"type": "number"}),
              a={"type": "array", "items": _obj(y={"type": "integer"})},
              e={"oneOf": [{"const": 1, "title": "ONE"}]})  # fmt: skip
    assert schema_problems(ok, "T") == []
    assert schema_problems({"type": "object"}, "T") == []  # parses, but has no fields


def test_json_parse_refuses_what_python_writes_by_default() -> None:
    assert json_problem(json.dumps({"a": float("nan")}).encode()) is not None
    assert json_problem(json.dumps({"a": float("inf")}).encode()) is not None
    assert json_problem(b'{"a": 1') is not None
    assert json_problem(b'{"a": 1.5, "b": [null]}') is None


def test_a_metrics_schema_lists_each_vehicle_and_leaves_out_nulls() -> None:
    m = {"scenario": "s", "seed": 0, "collided": False, "collisions": [], "diverged": None,
         "min_gap_m": {"1": 3.0, "2": 4}, "evaluation_window_s": [0.0, 1],
         "dos": [{"vehicle": 1, "detection_latency_s": {"max": None, "mean": None, "detected": 0}},
                 {"vehicle": 2, "detection_latency_s": {"max": 0.02, "detected": 1}}],
         "real_time_factor": None}  # fmt: skip
    v = without_nulls(m)
    assert "diverged" not in v and "real_time_factor" not in v
    assert v["dos"][0]["detection_latency_s"] == {"detected": 0}
    s = derived_schema(v, METRICS_SCHEMA)
    assert schema_problems(s, "nvsc.Metrics") == []
    assert s["properties"]["min_gap_m"]["properties"] == {"1": {"type": "number"},
                                                           "2": {"type": "number"}}  # fmt: skip
    # The items of an empty array come from the declaration; the union of the dos entries.
    assert s["properties"]["collisions"]["items"]["properties"]["t"] == {"type": "number"}
    lat = s["properties"]["dos"]["items"]["properties"]["detection_latency_s"]["properties"]
    assert set(lat) == {"max", "detected"}
    assert s["properties"]["evaluation_window_s"]["items"] == {"type": "number"}


_scalars = st.one_of(st.booleans(), st.integers(-(2**40), 2**40),
                     st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=5))  # fmt: skip
_values = st.recursive(
    _scalars | st.none(),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=20,
)  # fmt: skip


@given(st.dictionaries(st.text(max_size=4), _values, max_size=5))
def test_derived_schemas_parse_and_list_every_field(value: dict[str, Any]) -> None:
    v = without_nulls(value)
    if _has_nested_list(v):  # lists of lists: nvsc writes none, Foxglove reads none
        return
    if any(x is None for x in _leaves(v)):  # a null inside a list: not left out
        return
    s = derived_schema(v)
    assert schema_problems(s, "T") == []
    assert set(s["properties"]) == set(v)


def _leaves(v: Any) -> list[Any]:
    if isinstance(v, dict):
        return [x for y in v.values() for x in _leaves(y)]
    if isinstance(v, list):
        return [x for y in v for x in _leaves(y)]
    return [v]


def _has_nested_list(v: Any) -> bool:
    if isinstance(v, dict):
        return any(_has_nested_list(x) for x in v.values())
    if isinstance(v, list):
        return any(isinstance(x, list) or _has_nested_list(x) for x in v)
    return False
