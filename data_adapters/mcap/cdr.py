"""ROS 2 CDR messages of one schema → columns of chosen fields, a batch of messages at a time.

The schema text is parsed by ``mcap-ros2-support``'s parser (the one its decoder, the
reference, uses), so both read the same layout. Per message, a short Python walk reads only
what moves the fields: string lengths and sequence counts, with CDR alignment (relative to the
end of the 4-byte encapsulation header; the header's endianness bit is honoured, as the
reference does). Runs of fixed-size fields are skipped in one step, by a size precomputed for
each start offset modulo 8. The walk records where each wanted field lies; numpy then reads
every value of the batch at once from the concatenated payloads (each placed at an offset
≡ 4 mod 8, so that every aligned field is an element of a typed view).

A wanted field is a path of primitive fields (``transforms[].transform.translation.x``; ``[]``
enters a sequence): each sequence in a path is a *group* whose elements are rows (the root
group's rows are the messages). A message that ends before a field does, or whose string is
not UTF-8, is a :class:`CdrError` naming that field.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from data_adapters.mcap.cdr_batch import PRIM_SIZE, Batch, CdrError, Leaf

_U32 = {True: struct.Struct("<I").unpack_from, False: struct.Struct(">I").unpack_from}
_FIXED, _STRING, _SEQ_PRIM, _SEQ = range(4)


@dataclass
class _Group:
    path: str
    parent: str | None
    width: int = 0  # recorded values per row
    rows: list = field(default_factory=list)


def _msgdefs(schema_name: str, schema_text: str) -> dict[str, Any]:
    # the reference decoder's own schema parser (a private helper of mcap_ros2, hence the
    # upper bound on mcap-ros2-support in pyproject.toml), so that both read a schema alike
    from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef

    defs: dict[str, Any] = {"builtin_interfaces/Time": TimeDefinition,
                            "builtin_interfaces/Duration": TimeDefinition}

    def add(full: str, short: str, spec: Any) -> None:
        defs[full] = spec
        defs[short] = spec

    _for_each_msgdef(schema_name, schema_text, add)
    return defs


class Layout:
    """The walk of one schema for a set of wanted fields, and the batch decoder."""

    def __init__(self, schema_name: str, schema_text: str, wanted: list[str],
                 optional: tuple[str, ...] = ()) -> None:
        """``wanted``: the fields to read; those in ``optional`` may be absent from the
        schema (:meth:`has` tells)."""
        self._defs = _msgdefs(schema_name, schema_text)
        if schema_name not in self._defs:
            raise CdrError(f"the schema text does not define '{schema_name}'", "")
        self.leaves: dict[str, Leaf | None] = {p: None for p in wanted}
        self.groups: dict[str, _Group] = {"": _Group("", None)}
        self.prog = self._compile(self._defs[schema_name], "", "", set(wanted))
        missing = [p for p, leaf in self.leaves.items() if leaf is None and p not in optional]
        if missing:
            raise CdrError(f"schema '{schema_name}' has no field '{missing[0]}'", missing[0])

    def has(self, path: str) -> bool:
        return self.leaves.get(path) is not None

    # -- compilation ---------------------------------------------------------------------

    def _spec(self, ftype: Any, name: str) -> Any:
        spec = self._defs.get(f"{ftype.pkg_name}/{ftype.type}")
        if spec is None:
            raise CdrError(f"no definition of type '{ftype.pkg_name}/{ftype.type}' (field "
                           f"'{name}')", name)
        return spec

    def _items(self, spec: Any) -> list:
        """(name, type) of the fields; an empty message holds one uint8 (as ROS 2 writes)."""
        if not spec.fields:
            from mcap_ros2._vendor.rosidl_adapter.parser import Type
            return [("structure_needs_at_least_one_member", Type("uint8"))]
        return [(f.name, f.type) for f in spec.fields]

    def _flat_fixed(self, spec: Any) -> list | None:
        """The primitives of a struct with no string or sequence inside, in order, as
        (relative path, type, count); None when it holds one."""
        out = []
        for name, ft in self._items(spec):
            n = ft.array_size if ft.is_array and ft.is_fixed_size_array() else 1
            if ft.is_array and not ft.is_fixed_size_array():
                return None
            if ft.is_primitive_type():
                if ft.type not in PRIM_SIZE:
                    return None
                out.append((name, ft.type, n))
            else:
                sub = self._flat_fixed(self._spec(ft, name))
                if sub is None:
                    return None
                for _ in range(n):
                    out += [(f"{name}.{p}", t, c) for p, t, c in sub] if n == 1 else \
                        [(None, t, c) for _p, t, c in sub]
        return out

    def _compile(self, spec: Any, prefix: str, group: str, wanted: set[str]) -> list:
        """The walk of ``spec`` at path ``prefix`` inside ``group``: a list of ops."""
        ops: list = []
        block: list = []  # the pending run of fixed primitives: (path or None, type, count)

        def close() -> None:
            if block:
                ops.append(self._fixed_op(list(block), group, wanted))
                block.clear()

        for name, ft in self._items(spec):
            path = f"{prefix}{name}"
            fixed_n = ft.array_size if ft.is_array and ft.is_fixed_size_array() else None
            if ft.is_primitive_type() and ft.type in PRIM_SIZE:
                if ft.is_array and fixed_n is None:
                    close()
                    ops.append((_SEQ_PRIM, PRIM_SIZE[ft.type], path))
                else:
                    block.append((path, ft.type, fixed_n or 1))
            elif ft.is_primitive_type():  # string (wstring: the reference cannot read it)
                if ft.type != "string":
                    raise CdrError(f"field '{path}' of type {ft.type} is not supported", path)
                close()
                if ft.is_array:
                    elem = [(_STRING, -1, f"{path}[]")]
                    ops.append((_SEQ, fixed_n, elem, None, None, path))
                else:
                    ops.append((_STRING, self._want_string(path, group, wanted), path))
            else:
                sub = self._spec(ft, path)
                flat = self._flat_fixed(sub)
                if not ft.is_array and flat is not None:
                    block += [(None if p is None else f"{path}.{p}", t, c) for p, t, c in flat]
                    continue
                close()
                if not ft.is_array:
                    ops += self._compile(sub, f"{path}.", group, wanted)
                    continue
                inner = f"{path}[]"
                rec = any(w.startswith(inner + ".") for w in wanted)
                if rec:
                    self.groups[inner] = _Group(inner, group)
                elem = self._compile(sub, f"{inner}.", inner if rec else group,
                                     wanted if rec else set())
                sizes = self._sizes(flat) if flat is not None else None
                ops.append((_SEQ, fixed_n, elem, inner if rec else None, sizes, path))
        close()
        return ops

    def _want_string(self, path: str, group: str, wanted: set[str]) -> int:
        if path not in wanted:
            return -1
        g = self.groups[group]
        self.leaves[path] = Leaf(path, group, "string", 1, g.width)
        g.width += 2
        return g.width - 2

    @staticmethod
    def _sizes(flat: list) -> tuple:
        """Byte size of a fixed run starting at each offset modulo 8 (CDR alignment)."""
        out = []
        for r in range(8):
            pos = r
            for _p, t, c in flat:
                s = PRIM_SIZE[t]
                pos += (-pos) % s + s * c
            out.append(pos - r)
        return tuple(out)

    def _fixed_op(self, flat: list, group: str, wanted: set[str]) -> tuple:
        sizes = self._sizes(flat)
        hits = [(i, p) for i, (p, _t, _c) in enumerate(flat) if p in wanted]
        slot = -1
        if hits:
            g = self.groups[group]
            slot, g.width = g.width, g.width + 1
            for i, p in hits:
                rel = []
                for r in range(8):
                    pos = r
                    for _p, t, c in flat[:i]:
                        s = PRIM_SIZE[t]
                        pos += (-pos) % s + s * c
                    s = PRIM_SIZE[flat[i][1]]
                    rel.append(pos + (-pos) % s - r)
                self.leaves[p] = Leaf(p, group, flat[i][1], flat[i][2], slot, tuple(rel))
        name = next((p for p, _t, _c in flat if p), "(fixed fields)")
        return (_FIXED, sizes, slot, name)

    # -- the walk ------------------------------------------------------------------------

    def _walk(self, ops: list, d: bytes, pos: int, n: int, le: bool, row: list, msg: int,
              parent: int) -> int:
        """Walk ``ops`` from ``pos`` (offsets relative to the message start, header
        included); append this row's recorded values to ``row``; returns the end."""
        for op in ops:
            kind = op[0]
            if kind == _FIXED:
                if op[2] >= 0:
                    row.append(pos)
                pos += op[1][(pos - 4) & 7]
            elif kind == _STRING:
                pos += (-pos) & 3
                if pos + 4 > n:
                    raise CdrError("the message ends inside this field's length", op[2])
                ln = _U32[le](d, pos)[0]
                pos += 4
                if op[1] >= 0:
                    row.append(pos)
                    row.append(ln)
                pos += ln
            elif kind == _SEQ_PRIM:
                pos += (-pos) & 3
                if pos + 4 > n:
                    raise CdrError("the message ends inside this field's length", op[2])
                cnt = _U32[le](d, pos)[0]
                pos += 4
                if cnt:
                    s = op[1]
                    pos += ((4 - pos) % s if s > 1 else 0) + s * cnt
            else:
                pos = self._walk_seq(op, d, pos, n, le, row, msg, parent)
            if pos > n:
                raise CdrError(f"the message ({n} bytes) ends inside this field", op[-1])
        return pos

    def _walk_seq(self, op: tuple, d: bytes, pos: int, n: int, le: bool, row: list, msg: int,
                  parent: int) -> int:
        _k, fixed_n, elem, gname, sizes, name = op
        cnt = fixed_n
        if cnt is None:
            pos += (-pos) & 3
            if pos + 4 > n:
                raise CdrError("the message ends inside this field's length", name)
            cnt = _U32[le](d, pos)[0]
            pos += 4
        rows = None if gname is None else self.groups[gname].rows
        if sizes is not None and rows is None:  # fixed elements, not wanted: skipped, in one
            while cnt > 0 and pos <= n:  # step once the start offset modulo 8 stops changing
                r = (pos - 4) & 7
                s = sizes[r]
                if (r + s) & 7 == r:
                    return pos + s * cnt
                pos += s
                cnt -= 1
            return pos
        if sizes is not None:  # fixed elements, wanted: one block each, its start recorded
            for i in range(cnt):
                rows.append([msg, parent, pos])
                pos += sizes[(pos - 4) & 7]
                if pos > n:
                    raise CdrError(f"the message ({n} bytes) ends inside this field", f"{name}[{i}]")
            return pos
        me = parent if rows is None else None
        for i in range(cnt):
            try:
                if rows is None:
                    pos = self._walk(elem, d, pos, n, le, row, msg, me)
                else:
                    r = [msg, parent]
                    pos = self._walk(elem, d, pos, n, le, r, msg, len(rows))
                    rows.append(r)
            except CdrError as exc:
                inner = exc.field[len(name) + 2:] if exc.field.startswith(name + "[]") else ""
                exc.field = f"{name}[{i}]{inner}"
                raise
            if pos > n:
                raise CdrError(f"the message ({n} bytes) ends inside this field", f"{name}[{i}]")
        return pos

    # -- the batch -----------------------------------------------------------------------

    def decode(self, payloads: list[bytes]) -> Batch:
        """The wanted fields of ``payloads`` (all of this schema). CdrError: ``index`` set
        to the failing message's position."""
        for g in self.groups.values():
            g.rows = []
        root = self.groups[""]
        starts = np.empty(len(payloads), dtype=np.int64)
        little = np.empty(len(payloads), dtype=bool)
        pieces, at = [], 0
        for k, d in enumerate(payloads):
            n = len(d)
            try:
                if n < 4:
                    raise CdrError(f"{n} bytes, shorter than the 4-byte CDR header", "")
                le = bool(d[1] & 1)
                row = [k, -1]
                self._walk(self.prog, d, 4, n, le, row, k, k)
            except CdrError as exc:
                exc.index = k
                raise
            root.rows.append(row)
            pad = (4 - at) & 7
            pieces.append(b"\0" * pad)
            pieces.append(d)
            starts[k], little[k] = at + pad, le
            at += pad + n
        pieces.append(b"\0" * (((-at) & 7) + 8))
        return Batch(self, b"".join(pieces), starts, little, payloads)
