"""Message decoding per encoding (json, protobuf, ROS 2 cdr) and strict field access.

Decoders are built per channel and only for the channels in use. JSON messages are checked
against the jsonschema their channel claims (:mod:`.json_check`); the accessors below
then read the fields the adapter needs from JSON dicts, protobuf messages and ROS 2 messages
alike, and a missing, null or mistyped field in a JSON message is an :class:`InputError` with the
topic, the log time and the field (protobuf and CDR have no nulls: absent fields are defaults).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from data_adapters.errors import InputError
from data_adapters.mcap.json_check import compile_schema, parse_json_schema

if TYPE_CHECKING:
    from data_adapters.mcap.container import Channel, Scan


@dataclass(frozen=True)
class Ctx:
    """Where a value comes from, for error messages."""

    path: str
    topic: str
    log_time: int

    def error(self, what: str, fld: str | None = None) -> InputError:
        return InputError(f"message on '{self.topic}' at log time {self.log_time} ns: {what}",
                          file=self.path, field=fld)


def decode_channel(scan: Scan, ch: Channel) -> Iterator[tuple[int, Any]]:
    """(log_time, decoded message) of one channel's kept payloads, one message at a time (a
    decoded message lives only while its caller reduces it to rows); InputError naming the
    channel when its encoding is unsupported or a package is missing (at once), or when a
    message does not decode (when it is reached)."""
    dec = message_decoder(scan.path, ch, scan.schemas.get(ch.schema_id))
    return ((t, dec(t, data)) for t, data in scan.messages.get(ch.id, []))


def message_decoder(path: str, ch: Channel, schema: Any) -> Callable[[int, bytes], Any]:
    """``f(log_time ns, payload) -> message`` for one channel (``schema``: its MCAP schema
    record or None): JSON checked against the jsonschema the channel claims, protobuf and ROS 2
    cdr through their packages. InputError naming the channel when it cannot have a decoder
    (at once) and, from ``f``, naming the message that does not decode."""
    enc = ch.message_encoding
    name = "" if schema is None else schema.name
    label = f"channel {ch.id} '{ch.topic}'"
    if enc == "json":
        js = None
        if schema is not None and schema.encoding == "jsonschema" and schema.data.strip():
            js = parse_json_schema(schema.data)
            if js is None:
                raise InputError(f"{label}: its jsonschema '{name}' is not a JSON object, so its "
                                 f"messages cannot be checked", file=path, field=ch.topic)
        try:
            checker = compile_schema(js) if js else None
        except RecursionError:
            raise InputError(f"{label}: its jsonschema '{name}' is nested too deeply",
                             file=path, field=ch.topic) from None
        return _json_decoder(checker, label, ch.topic, name, path)
    return _binary_decoder(path, ch, schema, label)


def _json_decoder(checker: Any, label: str, topic: str, name: str,
                  path: str) -> Callable[[int, bytes], Any]:
    def decode(t: int, data: bytes) -> Any:
        try:
            msg = json.loads(data)
            err = None if checker is None else checker(msg)
        except RecursionError:
            raise InputError(f"{label}: message at log time {t} ns is nested too deeply "
                             f"to read", file=path, field=topic) from None
        except ValueError as exc:
            raise InputError(f"{label}: message at log time {t} ns is not JSON ({exc})",
                             file=path) from exc
        if err is not None:
            fld = err[0] or "(message)"
            raise InputError(f"message on '{topic}' at log time {t} ns does not match "
                             f"its schema '{name}': field '{fld}': {err[1]}", file=path,
                             field=fld)
        return msg
    return decode


def _binary_decoder(path: str, ch: Channel, schema: Any,
                    label: str) -> Callable[[int, bytes], Any]:
    """The protobuf or ROS 2 decoder of a channel; InputError when there is none."""
    enc = ch.message_encoding
    name = "" if schema is None else schema.name
    if enc == "protobuf":
        try:
            from mcap_protobuf.decoder import DecoderFactory
        except ImportError as exc:
            raise InputError(f"{label}: message encoding 'protobuf' needs the package "
                             f"mcap-protobuf-support (pip install mcap-protobuf-support)",
                             file=path) from exc
        try:
            dec = DecoderFactory().decoder_for(enc, schema)
        except Exception as exc:  # noqa: BLE001 - bad descriptor data
            raise InputError(f"{label}: cannot build the protobuf decoder ({exc})",
                             file=path) from exc
        if dec is None:
            raise InputError(f"{label}: protobuf messages without a protobuf schema", file=path)
    elif enc == "cdr":
        try:
            from mcap_ros2.decoder import DecoderFactory as Ros2Factory
        except ImportError as exc:
            raise InputError(f"{label}: message encoding 'cdr' (ROS 2) needs the package "
                             f"mcap-ros2-support (pip install 'navsim-lite[ros2]')",
                             file=path) from exc
        if schema is None or schema.encoding != "ros2msg":
            got = "no schema" if schema is None else f"schema encoding '{schema.encoding}'"
            raise InputError(f"{label}: message encoding 'cdr' needs a ros2msg schema, got "
                             f"{got}", file=path)
        try:
            dec = Ros2Factory().decoder_for(enc, schema)
        except Exception as exc:  # noqa: BLE001 - bad message definition text
            raise InputError(f"{label}: cannot parse the ROS 2 message definition of "
                             f"'{name}' ({exc})", file=path) from exc
    else:
        raise InputError(f"{label}: unsupported message encoding '{enc}' (supported: json, "
                         f"protobuf, cdr)", file=path)

    def decode(t: int, data: bytes) -> Any:
        try:
            return dec(data)
        except Exception as exc:  # noqa: BLE001 - any decoder failure
            raise InputError(f"{label}: cannot decode the message at log time {t} ns "
                             f"({type(exc).__name__}: {exc})", file=path) from exc
    return decode


def encoding_problems(scan: Scan, chans: list[Channel]) -> list[str]:
    """One text per channel whose messages cannot be decoded here (unsupported encoding,
    missing package, schema of the wrong kind), so that all are reported together."""
    out = []
    for ch in chans:
        enc = ch.message_encoding
        schema = scan.schemas.get(ch.schema_id)
        label = f"channel {ch.id} '{ch.topic}'"
        if enc == "json":
            continue
        if enc == "protobuf":
            try:
                import mcap_protobuf.decoder  # noqa: F401
            except ImportError:
                out.append(f"{label}: message encoding 'protobuf' needs the package "
                           f"mcap-protobuf-support (pip install mcap-protobuf-support)")
        elif enc == "cdr":
            try:
                import mcap_ros2.decoder  # noqa: F401
            except ImportError:
                out.append(f"{label}: message encoding 'cdr' (ROS 2) needs the package "
                           f"mcap-ros2-support (pip install 'navsim-lite[ros2]')")
                continue
            if schema is None or schema.encoding != "ros2msg":
                got = "no schema" if schema is None else \
                    f"schema encoding '{schema.encoding}'"
                out.append(f"{label}: message encoding 'cdr' needs a ros2msg schema, got {got}")
        else:
            out.append(f"{label}: unsupported message encoding '{enc}' (supported: json, "
                       f"protobuf, cdr)")
    return out


# --------------------------------------------------------------------------------------------
# Field access (JSON dicts strictly; protobuf / ROS objects by attribute)


def get(o: Any, key: str, ctx: Ctx, where: str = "", *, required: bool = True,
        default: Any = None) -> Any:
    """Field ``key`` of ``o``. JSON: a missing required key or a null is an error."""
    full = f"{where}.{key}" if where else key
    if isinstance(o, dict):
        if key not in o:
            if required:
                raise ctx.error(f"field '{full}' is missing", full)
            return default
        v = o[key]
        if v is None:
            if required:
                raise ctx.error(f"field '{full}' is null", full)
            return default
        return v
    if o is None:
        raise ctx.error(f"field '{where}' is missing", where or None)
    return getattr(o, key, default)


def submessage(o: Any, key: str, ctx: Ctx, where: str = "") -> Any:
    """A required message-typed field: :func:`get`, and for protobuf also its presence (an
    absent ``pose`` or ``size`` would otherwise read as zeros)."""
    v = get(o, key, ctx, where)
    has = getattr(o, "HasField", None)
    if has is not None:
        try:
            present = has(key)
        except ValueError:  # not a message field
            present = True
        if not present:
            full = f"{where}.{key}" if where else key
            raise ctx.error(f"field '{full}' is not set (protobuf)", full)
    return v


def num(o: Any, key: str, ctx: Ctx, where: str = "", *, required: bool = True,
        default: float = 0.0) -> float:
    v = get(o, key, ctx, where, required=required, default=default)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        full = f"{where}.{key}" if where else key
        raise ctx.error(f"field '{full}' must be a number, got {type(v).__name__} {v!r}", full)
    try:
        return float(v)
    except OverflowError:  # a JSON integer beyond the float range
        full = f"{where}.{key}" if where else key
        raise ctx.error(f"field '{full}' is out of range ({v!r:.40}…)", full) from None


def text(o: Any, key: str, ctx: Ctx, where: str = "", *, required: bool = True) -> str:
    v = get(o, key, ctx, where, required=required, default="")
    if not isinstance(v, str):
        full = f"{where}.{key}" if where else key
        raise ctx.error(f"field '{full}' must be a string, got {type(v).__name__}", full)
    return v


def vec3(o: Any, ctx: Ctx, where: str) -> tuple[float, float, float]:
    """(x, y, z) of a vector/point field value ``o`` (JSON: all three required)."""
    if o is None:
        raise ctx.error(f"field '{where}' is missing", where)
    return (num(o, "x", ctx, where), num(o, "y", ctx, where), num(o, "z", ctx, where))


def quat(o: Any, ctx: Ctx, where: str) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a quaternion field value ``o`` (JSON: all four required)."""
    if o is None:
        raise ctx.error(f"field '{where}' is missing", where)
    return (num(o, "x", ctx, where), num(o, "y", ctx, where), num(o, "z", ctx, where),
            num(o, "w", ctx, where))


def pose(o: Any, ctx: Ctx, where: str) -> tuple[tuple, tuple]:
    """(position, orientation) of a Pose field value ``o``."""
    return (vec3(get(o, "position", ctx, where), ctx, f"{where}.position"),
            quat(get(o, "orientation", ctx, where), ctx, f"{where}.orientation"))


def time_ns(o: Any, ctx: Ctx, where: str) -> int:
    """A time stamp in ns: JSON ``{sec, nsec}`` (integers), ``google.protobuf.Timestamp``
    (``seconds``, ``nanos``) or ROS ``builtin_interfaces/Time`` (``sec``, ``nanosec``)."""
    if o is None:
        raise ctx.error(f"field '{where}' is missing", where)
    if isinstance(o, dict):
        sec, nsec = get(o, "sec", ctx, where), get(o, "nsec", ctx, where)
        for k, v in (("sec", sec), ("nsec", nsec)):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ctx.error(f"field '{where}.{k}' must be an integer, got "
                                f"{type(v).__name__} {v!r}", f"{where}.{k}")
    elif hasattr(o, "seconds"):
        sec, nsec = int(o.seconds), int(o.nanos)
    elif hasattr(o, "sec") and hasattr(o, "nanosec"):
        sec, nsec = int(o.sec), int(o.nanosec)
    else:
        raise ctx.error(f"field '{where}' must be a time stamp object {{sec, nsec}}, got "
                        f"{type(o).__name__} {o!r:.60}", where)
    ns = sec * 10**9 + nsec
    if not -(2**63) <= ns < 2**63:
        raise ctx.error(f"field '{where}' is out of range ({sec} s): not a time stamp", where)
    return ns


def finite(values: tuple, ctx: Ctx, where: str) -> tuple:
    if not all(math.isfinite(v) for v in values):
        raise ctx.error(f"field '{where}' is not finite: {values}", where)
    return values
