"""The JSON-schema checker (data_adapters/mcap/json_check.py): the generated validator agrees
with the plain checker on randomized schemas (malformed keywords included) and values built to
nearly match them; keywords of the wrong kind are ignored, never a traceback; schema text
never becomes code."""

from __future__ import annotations

import math
import random

from data_adapters.mcap import json_check as J
from data_adapters.mcap.schemas import JSON_SCHEMAS

_TYPE_NAMES = ["integer", "number", "string", "boolean", "null", "object", "array"]
_ODD = ["", "a\"b", "x'); import os; ('", "\n", "__class__", "ü", "C[0]"]


def _scalar(rng: random.Random):
    return rng.choice([0, 1, -3, 2**70, 1.5, -0.0, math.inf, math.nan, True, False, None, "",
                       "car", *_ODD])


def _schema(rng: random.Random, depth: int = 0):
    if depth > 3 or rng.random() < 0.2:
        return rng.choice([{}, {"type": rng.choice(_TYPE_NAMES)}, 5, "x"])
    s: dict = {}
    r = rng.random()
    if r < 0.6:
        s["type"] = rng.choice(_TYPE_NAMES)
    elif r < 0.75:
        s["type"] = rng.sample(_TYPE_NAMES, rng.randint(1, 3))
    elif r < 0.85:
        s["type"] = rng.choice([5, None, ["integer", 3], "thing", []])
    if rng.random() < 0.15:
        s["enum"] = rng.choice([[_scalar(rng) for _ in range(3)], 5, "ab", {"a": 1}])
    if rng.random() < 0.15:
        s["minimum"] = rng.choice([0, -1.5, 10**30, "a", True, None])
    if s.get("type") in ("object", None) or rng.random() < 0.2:
        keys = rng.sample(["x", "y", "pose", "id", *_ODD], rng.randint(0, 4))
        if rng.random() < 0.9:
            s["properties"] = {k: _schema(rng, depth + 1) for k in keys}
        else:
            s["properties"] = rng.choice([[1], "x", 3])
        if rng.random() < 0.5:
            s["required"] = rng.choice([keys[:2], keys + ["absent"], 5, [[1], "x"], "x"])
    if s.get("type") in ("array", None) or rng.random() < 0.2:
        s["items"] = rng.choice([_schema(rng, depth + 1), 3, [{}]])
    return s


def _value(rng: random.Random, s, depth: int = 0):
    """A value shaped by ``s`` (the plain checker's reading of it), perturbed now and then."""
    if depth > 5 or not isinstance(s, dict) or rng.random() < 0.08:
        return _scalar(rng) if rng.random() < 0.7 else rng.choice([{}, [], {"x": 1}, [1]])
    allowed, types, enum, minimum, props, required, items = J._keywords(s)
    if enum is not None and rng.random() < 0.6:
        return rng.choice(enum) if enum else None
    names = allowed if types is not None else _TYPE_NAMES
    t = rng.choice(names)
    if t == "object":
        out = {k: _value(rng, sub, depth + 1) for k, sub in props if rng.random() < 0.9}
        for k in required:
            if k not in out and rng.random() < 0.9:
                out[k] = _scalar(rng)
        if rng.random() < 0.2:
            out["extra"] = _scalar(rng)
        return out
    if t == "array":
        return [_value(rng, items, depth + 1) for _ in range(rng.randint(0, 3))]
    if t == "integer":
        v = rng.choice([0, 5, -7, 2**64, True])
    elif t == "number":
        v = rng.choice([0, 2.5, -1e300, math.nan, 3])
    elif t == "string":
        v = rng.choice(["", "a", *_ODD])
    elif t == "boolean":
        v = rng.choice([True, False, 1])
    else:
        v = None
    if minimum is not None and rng.random() < 0.5:
        v = minimum + rng.choice([-1, 0, 1])
    return v


def test_the_validator_agrees_with_the_plain_checker_on_random_schemas():
    rng = random.Random(20261225)
    schemas = list(JSON_SCHEMAS.values()) + [_schema(rng) for _ in range(600)]
    n_pass = n_fail = 0
    for s in schemas:
        plain, fast = J._plain(s), J._validator(s)
        assert fast is not None
        for _ in range(40):
            v = _value(rng, s)
            ok = plain(v) is None
            assert fast(v) == ok, (s, v, plain(v))
            assert (J.compile_schema(s)(v) is None) == ok
            n_pass += ok
            n_fail += not ok
    assert n_pass > 3000 and n_fail > 3000  # both sides are exercised


def test_keywords_of_the_wrong_kind_are_ignored():
    for s in ({"enum": 5}, {"minimum": "a"}, {"required": 5}, {"properties": [1]},
              {"type": 5}, {"type": [None]}, {"items": 3}, {"required": [[1], "k"]},
              {"properties": {"a": {"enum": 5, "minimum": None}}}):
        check = J.compile_schema(s)
        for v in ({"a": 1}, 3, [1], None, "s"):
            err = check(v)
            assert err is None or (s.get("required") == [[1], "k"] and err == ("k", "missing"))


def test_a_field_name_is_data_not_code():
    key = "x'): __import__('os').system('false') #"
    check = J.compile_schema({"type": "object", "required": [key],
                              "properties": {key: {"type": "integer"}}})
    assert check({key: 3}) is None
    assert check({key: "3"}) == (key, "expected integer, got string")
    assert check({}) == (key, "missing")


def test_a_schema_too_large_to_generate_keeps_the_plain_checker():
    big = {"type": "object", "properties": {f"k{i}": {"type": "number"}
                                            for i in range(J._MAX_NODES + 1)}}
    assert J._validator(big) is None
    assert J.compile_schema(big)({"k7": "x"}) == ("k7", "expected number, got string")


def test_errors_name_the_field_as_before():
    check = J.compile_schema(JSON_SCHEMAS["foxglove.SceneUpdate"])
    msg = {"entities": [{"timestamp": {"sec": 1, "nsec": 0}, "id": "a", "frame_id": "world",
                         "metadata": [], "cubes": [{"pose": {
                             "position": {"x": 1, "y": 2, "z": True},
                             "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                             "size": {"x": 1, "y": 1, "z": 1}}]}]}
    assert check(msg) == ("entities[0].cubes[0].pose.position.z",
                          "expected number, got boolean")
    msg["entities"][0]["cubes"][0]["pose"]["position"]["z"] = 0.5
    assert check(msg) is None


def test_a_deep_value_is_checked_only_as_deep_as_its_schema():
    """A value nested far beyond the recursion limit, against a two-level schema: checked to
    the schema's depth, never recursing into the rest."""
    v: list = []
    for _ in range(20_000):
        v = [v]
    assert J.compile_schema({"type": "array", "items": {"type": "array"}})(v) is None
    assert J.compile_schema({"type": "array", "items": {"type": "integer"}})(v) == \
        ("[0]", "expected integer, got array")
