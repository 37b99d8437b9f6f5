"""What Foxglove and Lichtblick accept of a JSON-schema channel, and schemas derived from values.

Both read ``jsonschema`` channels with the same parser (Lichtblick's
``packages/mcap-support/src/parseJsonSchema.ts``, forked from Foxglove Studio's). It turns a
schema into message definitions and throws, dropping the whole topic, on anything else:

- the root and every nested object must say ``"type": "object"``; its fields are its
  ``properties`` (none listed: an object without fields, nothing to plot);
- a property's ``type`` must be one string of ``boolean``, ``string`` (without a
  ``contentEncoding`` other than ``base64``), ``number``, ``integer``, ``object`` or ``array``:
  ``null``, a list of types (``["number", "null"]``) or no ``type`` throws (``oneOf`` only of
  numeric ``const`` alternatives);
- an array must have ``items`` whose ``type`` is one of those scalars or ``object`` (arrays of
  arrays throw).

Messages are read with ``JSON.parse``: ``NaN`` and ``Infinity``, which Python's :mod:`json`
writes by default, make a message unreadable.

No npm package ships the parser (checked 2026-12: ``@lichtblick/mcap-support`` and
``@foxglove/mcap-support`` are not on npm; ``@foxglove/studio-base`` 1.48.0 imports the latter;
``@lichtblick/suite`` holds only the extension API), so :func:`schema_problems` applies its
rules here, and the tests run it on every channel of a simulation and a bus log.
"""

from __future__ import annotations

import json
import math
from typing import Any

_SCALARS = ("boolean", "string", "number", "integer")


def schema_problems(schema: Any, name: str) -> list[str]:
    """What the Foxglove/Lichtblick parser rejects in ``schema`` (empty: it parses).

    Parameters
    ----------
    schema
        A decoded JSON schema (the root of a channel's schema).
    name
        The schema's name, the start of each problem's field path.

    Returns
    -------
    list of str
        One line per problem: ``name.field: why``.
    """
    out: list[str] = []
    _object(schema, name, out)
    return out


def _object(schema: Any, path: str, out: list[str]) -> None:
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = schema.get("type") if isinstance(schema, dict) else schema
        out.append(f'{path}: expected "type": "object", got {json.dumps(got)}')
        return
    props = schema.get("properties", {})
    if not isinstance(props, dict):
        out.append(f"{path}: properties is not an object")
        return
    for field, spec in props.items():
        where = f"{path}.{field}"
        if not isinstance(spec, dict):
            out.append(f"{where}: not a schema")
            continue
        if isinstance(spec.get("oneOf"), list):
            if not all(isinstance(a, dict) and isinstance(a.get("const"), (int, float))
                       for a in spec["oneOf"]):  # fmt: skip
                out.append(f"{where}: oneOf alternatives must have number values")
            continue
        t = spec.get("type")
        if t in ("boolean", "number", "integer"):
            continue
        if t == "string":
            if spec.get("contentEncoding") not in (None, "base64"):
                out.append(f"{where}: unsupported contentEncoding {spec['contentEncoding']!r}")
        elif t == "object":
            _object(spec, where, out)
        elif t == "array":
            items = spec.get("items")
            it = items.get("type") if isinstance(items, dict) else None
            if it == "object":
                _object(items, where, out)
            elif it == "string" and items.get("contentEncoding") is not None:
                out.append(f"{where}: array items with a contentEncoding")
            elif it not in _SCALARS:
                out.append(f"{where}: unsupported array item type {json.dumps(it)}")
        else:
            out.append(f"{where}: unsupported type {json.dumps(t)}")


def json_problem(data: bytes) -> str | None:
    """Why ``JSON.parse`` would refuse a message (``NaN``, ``Infinity``, not JSON), or None."""

    def refuse(token: str) -> float:
        raise ValueError(f"{token} is not JSON")

    try:
        json.loads(data, parse_constant=refuse)
    except (ValueError, RecursionError) as exc:
        return str(exc)
    return None


def without_nulls(value: Any) -> Any:
    """``value`` with every object entry whose value is ``None`` left out (recursively).

    Foxglove has no nullable type: a field that may be missing is omitted instead.
    """
    if isinstance(value, dict):
        return {k: without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [without_nulls(v) for v in value]
    return value


def derived_schema(value: Any, hint: dict[str, Any] | None = None) -> dict[str, Any]:
    """A schema Foxglove parses that lists every field of ``value`` (a JSON object, no nulls).

    For objects whose keys depend on the run (per-vehicle and per-node maps), so that each
    field is a plottable path. ``hint`` (the declared schema, if any) gives the items of empty
    arrays and descriptions; an integer where ``hint`` says number is a number.
    """
    hint = hint or {}
    if isinstance(value, dict):
        props = hint.get("properties", {})
        other = hint.get("additionalProperties")
        other = other if isinstance(other, dict) else None
        out: dict[str, Any] = {
            "type": "object",
            "properties": {k: derived_schema(v, props.get(k, other)) for k, v in value.items()},
        }
    elif isinstance(value, list):
        item_hint = hint.get("items") if isinstance(hint.get("items"), dict) else None
        if value:
            item = derived_schema(value[0], item_hint)
            for v in value[1:]:
                item = _merge(item, derived_schema(v, item_hint))
        else:
            item = _declared(item_hint) if item_hint else {"type": "number"}
        out = {"type": "array", "items": item}
    else:
        t = _scalar(value)
        if t == "integer" and "number" in _names(hint):
            t = "number"
        out = {"type": t}
    if "description" in hint:
        out["description"] = hint["description"]
    return out


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """One schema for two items of an array (their fields' union; integer and number: number)."""
    if a.get("type") == "object" and b.get("type") == "object":
        props = dict(a["properties"])
        for k, v in b["properties"].items():
            props[k] = _merge(props[k], v) if k in props else v
        return {**a, "properties": props}
    if {a.get("type"), b.get("type")} == {"integer", "number"}:
        return {**a, "type": "number"}
    if a.get("type") == "array" and b.get("type") == "array":
        return {**a, "items": _merge(a["items"], b["items"])}
    return a


def _declared(hint: dict[str, Any]) -> dict[str, Any]:
    """A declared schema without nullable unions (for an empty array's items)."""
    out = {k: v for k, v in hint.items() if k not in ("required", "additionalProperties")}
    names = _names(hint) - {"null"}
    if names:
        out["type"] = names.pop() if len(names) == 1 else "number"
    if "properties" in hint:
        out["properties"] = {k: _declared(v) for k, v in hint["properties"].items()}
    if isinstance(hint.get("items"), dict):
        out["items"] = _declared(hint["items"])
    return out


def _names(spec: dict[str, Any] | None) -> set[str]:
    t = (spec or {}).get("type")
    return {t} if isinstance(t, str) else set(t or ())


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, int):
        return "integer"
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"a non-finite number ({v}) has no JSON form")
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, dict):
        return "object"
    if isinstance(v, list):
        return "array"
    raise ValueError(f"{type(v).__name__} has no JSON schema type")
