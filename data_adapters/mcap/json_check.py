"""A small JSON-schema checker, applied to every JSON message against the schema its channel
claims, so that a message of another shape is an error naming the field instead of a traceback
or silent zeros.

It covers the keywords the foxglove and navsim schemas use: ``type``, ``properties``,
``required``, ``items``, ``minimum``, ``enum``. Other keywords, and these with a value of the
wrong kind (an ``enum`` that is not an array, a ``minimum`` that is not a number, …), are
ignored. Types are exact: ``true`` is not an integer.

:func:`compile_schema` builds two checkers per channel: the plain one (closures, one per
schema node), which names the first mismatching field, and a generated validator that only
says yes or no, about twice as fast on the messages that match, which nearly all do. The
plain checker runs only on a message the validator rejects, so the errors are its own.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

_PYTYPES = {"null": (type(None),), "integer": (int,), "number": (int, float),
            "string": (str,), "object": (dict,), "array": (list,), "boolean": (bool,)}
_NUMBERS = (int, float)
_MAX_NODES = 5000  # larger schemas keep only the plain checker (the generated code is linear)

Checker = Callable[[Any], "tuple[str, str] | None"]


def parse_json_schema(data: bytes) -> dict | None:
    """A channel's jsonschema bytes → dict (None when empty or not JSON: nothing to check)."""
    try:
        out = json.loads(data.decode() or "null")
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    return out if isinstance(out, dict) else None


def _keywords(schema: dict) -> tuple:
    """(allowed type names, exact Python types or None, enum, minimum, properties,
    required, items) of one schema node, keywords of the wrong kind dropped."""
    t = schema.get("type")
    allowed = [t] if isinstance(t, str) else (t if isinstance(t, list) else None)
    types = None
    if allowed is not None and allowed and all(isinstance(a, str) and a in _PYTYPES
                                               for a in allowed):
        types = frozenset(c for a in allowed for c in _PYTYPES[a])
    enum = schema.get("enum")
    enum = enum if isinstance(enum, list) else None
    minimum = schema.get("minimum")
    minimum = minimum if type(minimum) in _NUMBERS else None
    props = schema.get("properties")
    props = list(props.items()) if isinstance(props, dict) else []
    required = schema.get("required")
    required = [k for k in required if isinstance(k, str)] if isinstance(required, list) else []
    items = schema.get("items") if isinstance(schema.get("items"), dict) else None
    return allowed, types, enum, minimum, props, required, items


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return f"number {value!r}"
    return {dict: "object", list: "array", str: "string"}.get(type(value), type(value).__name__)


def _join(key: str, sub: str) -> str:
    return key if not sub else (f"{key}{sub}" if sub.startswith("[") else f"{key}.{sub}")


def compile_schema(schema: Any) -> Checker:
    """A checker ``f(value) -> (field path, what) | None`` for ``schema``, built once per
    channel (RecursionError for a schema nested too deeply)."""
    plain = _plain(schema)
    fast = _validator(schema)
    if fast is None:
        return plain
    return lambda value: None if fast(value) else plain(value)


def _plain(schema: Any) -> Checker:
    """The checker that names the field; the field path is built only on a mismatch."""
    if not isinstance(schema, dict):
        return lambda value: None
    allowed, types, enum, minimum, props, required, items = _keywords(schema)
    props = [(k, _plain(v)) for k, v in props]
    items = _plain(items) if items is not None else None

    def check(value: Any):
        if types is not None and type(value) not in types:
            return "", f"expected {' or '.join(allowed)}, got {_kind(value)}"
        if enum is not None and value not in enum:
            return "", f"{value!r:.60} is not one of {enum!r:.80}"
        if minimum is not None and type(value) in _NUMBERS and value < minimum:
            return "", f"{value} is below the minimum {minimum}"
        if type(value) is dict:
            for key in required:
                if key not in value:
                    return key, "missing"
            for key, sub in props:
                if key in value:
                    err = sub(value[key])
                    if err is not None:
                        return _join(key, err[0]), err[1]
        elif items is not None and type(value) is list:
            for i, item in enumerate(value):
                err = items(item)
                if err is not None:
                    return _join(f"[{i}]", err[0]), err[1]
        return None

    return check


class _TooLarge(Exception):
    pass


def _validator(schema: Any) -> Callable[[Any], bool] | None:
    """``f(value) -> bool``, true exactly when :func:`_plain` finds no mismatch, as one
    generated Python function (the whole schema inline; its own values are closure constants,
    never source text). None for a schema over :data:`_MAX_NODES` nodes, or one too deeply
    nested for Python's compiler."""
    consts: list[Any] = []
    names = iter(range(1 << 30))

    def const(v: Any) -> str:
        consts.append(v)
        return f"c{len(consts) - 1}"

    def emit(s: Any, var: str, ind: str) -> list[str]:
        """Lines that return False when ``var`` does not match ``s``."""
        if next(names) > _MAX_NODES:
            raise _TooLarge
        if not isinstance(s, dict):
            return []
        _allowed, types, enum, minimum, props, required, items = _keywords(s)
        out = []
        only = next(iter(types)) if types is not None and len(types) == 1 else None
        if only in (dict, list):  # the one type: its body needs no test of its own
            out.append(f"{ind}if type({var}) is not {only.__name__}: return False")
        elif types is not None:
            out.append(f"{ind}if type({var}) not in {const(types)}: return False")
        if enum is not None:
            out.append(f"{ind}if {var} not in {const(enum)}: return False")
        if minimum is not None:
            out.append(f"{ind}if type({var}) in N and {var} < {const(minimum)}: return False")
        bi = ind if only is dict else ind + "    "
        body = [f"{bi}if {const(k)} not in {var}: return False" for k in required]
        for k, sub in props:
            x = f"x{next(names)}"
            lines = emit(sub, x, bi + "    ")
            if lines:
                body += [f"{bi}{x} = {var}.get({const(k)}, M)", f"{bi}if {x} is not M:", *lines]
        if body:
            out += body if only is dict else [f"{ind}if type({var}) is dict:", *body]
        if items is not None:
            y = f"x{next(names)}"
            bi = ind if only is list else ind + "    "
            lines = emit(items, y, bi + "    ")
            if lines:
                loop = [f"{bi}for {y} in {var}:", *lines]
                out += loop if only is list else [f"{ind}if type({var}) is list:", *loop]
        return out

    try:
        body = emit(schema, "v", "        ")
        src = ["def make(C, M, N):",
               *(f"    c{i} = C[{i}]" for i in range(len(consts))),
               "    def valid(v):", *body, "        return True", "    return valid", ""]
        namespace: dict[str, Any] = {}
        exec(compile("\n".join(src), "<jsonschema>", "exec"), namespace)  # noqa: S102
    except (_TooLarge, SyntaxError, MemoryError, RecursionError, ValueError):
        return None
    return namespace["make"](consts, object(), _NUMBERS)
