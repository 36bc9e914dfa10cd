"""MCAP container reading: records, chunks, compression, CRCs, truncation, metadata.

One pass over the file, record by record (no summary or index needed). Chunks are decompressed
here, not by the ``mcap`` library, so that an unknown compression, a failed decompression or a
CRC mismatch is an error naming the chunk instead of a silent drop. Messages are kept only for
channels whose schema the adapter knows or whose topic the caller asks for: the channels chosen
for decoding (:class:`~.streamed.Streaming`) are decoded into rows during the pass
(:mod:`.ros2_columns`, :mod:`.streamed`); the others keep their payloads, decoded later if the
clip uses them.

Whole-file compression: ``.mcap.zstd`` / ``.mcap.zst`` and ``.mcap.lz4`` (an lz4 frame) files are
decompressed as a stream.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from data_adapters.errors import InputError, lfs_pointer_error
from data_adapters.mcap.ros2_columns import ChannelColumns, is_column_schema, open_channel
from data_adapters.mcap.schemas import CLIP_RECORD, KNOWN_SCHEMAS, base_name
from data_adapters.mcap.streamed import StreamedChannel, Streaming

MCAP_SUFFIXES = (".mcap", ".mcap.zstd", ".mcap.zst", ".mcap.lz4")
_RECORD_HEAD = struct.Struct("<BQ").unpack_from  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ").unpack_from  # channel id, sequence, log, publish time


def is_mcap_name(name: str) -> bool:
    return name.endswith(MCAP_SUFFIXES)


# A whole-file compressed MCAP may expand to at most this many times its size on disk (and at
# least to MAX_INFLATE_FLOOR bytes): real logs compress 2–20×; a file of zeros compressed 30,000×
# would otherwise be read record by record for minutes (docs/adapters.md, "MCAP").
MAX_INFLATE_RATIO = 1000
MAX_INFLATE_FLOOR = 256 << 20


class _FullReader:
    """A read(n) that returns n bytes unless the stream ends (decompressors may return fewer),
    and stops with an ``InputError`` once more than ``limit`` bytes came out."""

    def __init__(self, inner: Any, path: str, compressed_size: int) -> None:
        self._inner = inner
        self._path = path
        self._compressed = compressed_size
        self._limit = max(MAX_INFLATE_FLOOR, MAX_INFLATE_RATIO * compressed_size)
        self._out = 0

    def __enter__(self) -> _FullReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            n = self._limit + 1 - self._out
        parts, got = [], 0
        while got < n:
            b = self._inner.read(min(n - got, 1 << 24))
            if not b:
                break
            parts.append(b)
            got += len(b)
            self._count(len(b))
        return b"".join(parts)

    def _count(self, n: int) -> None:
        self._out += n
        if self._out > self._limit:
            raise InputError(
                f"decompresses to more than {self._limit:,} bytes, over {MAX_INFLATE_RATIO}× "
                f"its {self._compressed:,} bytes on disk: a corrupt file or a decompression "
                f"bomb, not read further", file=self._path)

    def close(self) -> None:
        self._inner.close()


def open_mcap(path: str) -> Any:
    """A binary stream of the MCAP bytes of ``path`` (whole-file zstd/lz4 decompressed)."""
    try:
        fh = open(path, "rb")
    except FileNotFoundError as exc:
        raise InputError("MCAP file does not exist", file=path) from exc
    size = os.fstat(fh.fileno()).st_size
    if path.endswith((".zstd", ".zst")):
        import zstandard
        return _FullReader(zstandard.ZstdDecompressor().stream_reader(fh, closefd=True), path,
                           size)
    if path.endswith(".lz4"):
        import lz4.frame
        fh.close()
        return _FullReader(lz4.frame.open(path, "rb"), path, size)
    return fh


@dataclass
class Channel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int


@dataclass
class Scan:
    """What one pass found. ``messages``: channel id → [(log_time ns, payload bytes)] for the
    channels kept undecoded; ``columns``: channel id → the rows of a kept channel decoded
    during the pass (a :class:`~.ros2_columns.ChannelColumns` or
    :class:`~.streamed.StreamedChannel`; its payloads are not kept); ``counts``: channel id →
    number of messages (all channels)."""

    path: str
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: dict[int, list[tuple[int, bytes]]] = field(default_factory=dict)
    columns: dict[int, ChannelColumns | StreamedChannel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    truncated: str | None = None

    def kept(self) -> set[int]:
        """The channels whose messages were kept (as payloads or as decoded rows)."""
        return set(self.messages) | set(self.columns)

    def schema_name(self, ch: Channel) -> str:
        sc = self.schemas.get(ch.schema_id)
        return "" if sc is None else sc.name

    def topics(self) -> dict[str, list[Channel]]:
        out: dict[str, list[Channel]] = {}
        for ch in self.channels.values():
            out.setdefault(ch.topic, []).append(ch)
        return out

    def describe(self, limit: int = 12) -> str:
        """``'/tf' (tf2_msgs/msg/TFMessage, cdr, 120 msgs), …`` for error messages."""
        items = []
        for ch in sorted(self.channels.values(), key=lambda c: c.topic):
            items.append(f"'{ch.topic}' ({self.schema_name(ch) or 'no schema'}, "
                         f"{ch.message_encoding}, {self.counts.get(ch.id, 0)} msgs)")
        more = f", … {len(items) - limit} more" if len(items) > limit else ""
        return ", ".join(items[:limit]) + more if items else "no channels"


def _chunk_records(chunk: Any, index: int, path: str) -> list[Any]:
    """The records inside one chunk; InputError naming the chunk on any damage."""
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel as RChannel
    from mcap.records import Message, Schema

    where = (f"chunk {index} (messages {chunk.message_start_time}–{chunk.message_end_time} ns, "
             f"compression '{chunk.compression or 'none'}')")
    comp = chunk.compression
    if comp and chunk.uncompressed_size > max(MAX_INFLATE_FLOOR,
                                              MAX_INFLATE_RATIO * len(chunk.data)):
        raise InputError(f"{where}: declares {chunk.uncompressed_size:,} uncompressed bytes "
                         f"from {len(chunk.data):,} compressed, over {MAX_INFLATE_RATIO}×: a "
                         f"corrupt file or a decompression bomb, not read", file=path)
    try:
        if comp == "":
            data = chunk.data
        elif comp == "zstd":
            import zstandard
            # a stream read stops one byte past the declared size, whatever size the zstd
            # frame itself claims (decompress() would inflate a frame's own content size)
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as r:
                data = r.read(chunk.uncompressed_size + 1)
        elif comp == "lz4":
            import lz4.frame
            data = lz4.frame.decompress(chunk.data)
        else:
            raise InputError(f"{where}: unknown chunk compression '{comp}' (supported: none, "
                             f"zstd, lz4); its messages cannot be read", file=path)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors of any kind
        raise InputError(f"{where}: cannot decompress ({type(exc).__name__}: {exc})",
                         file=path) from exc
    if len(data) != chunk.uncompressed_size:
        raise InputError(f"{where}: decompressed to {len(data)} bytes, the chunk says "
                         f"{chunk.uncompressed_size}", file=path)
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise InputError(f"{where}: CRC mismatch (stored {chunk.uncompressed_crc}, computed "
                         f"{zlib.crc32(data)}): the chunk is corrupt", file=path)
    out: list[Any] = []
    pos, end = 0, len(data)
    try:
        while pos < end:
            opcode, length = _RECORD_HEAD(data, pos)
            start, pos = pos + 9, pos + 9 + length
            if pos > end:
                raise ValueError("a record runs past the end of the chunk")
            if opcode == Opcode.MESSAGE:  # parsed here: the library's stream reader costs
                if length < 22:           # ~10 µs a message
                    raise ValueError("a message record shorter than its header")
                cid, seq, log_time, pub = _MESSAGE_HEAD(data, start)
                out.append(Message(channel_id=cid, sequence=seq, log_time=log_time,
                                   publish_time=pub, data=data[start + 22:pos]))
            elif opcode == Opcode.CHANNEL:
                out.append(RChannel.read(ReadDataStream(io.BytesIO(data[start:pos]))))
            elif opcode == Opcode.SCHEMA:
                out.append(Schema.read(ReadDataStream(io.BytesIO(data[start:pos]))))
    except Exception as exc:  # noqa: BLE001 - malformed records inside the chunk
        raise InputError(f"{where}: malformed record inside the chunk ({type(exc).__name__})",
                         file=path) from exc
    return out


def iter_records(path: str) -> Iterator[Any]:
    """All records of the file in order, chunks expanded (see :func:`_chunk_records`).
    Stops after the footer; raises the reader's exceptions on a truncated file."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open_mcap(path) as fh:
        n_chunk = 0
        for rec in StreamReader(fh, emit_chunks=True, validate_crcs=True).records:
            if isinstance(rec, Chunk):
                yield from _chunk_records(rec, n_chunk, path)
                n_chunk += 1
            else:
                yield rec


def scan(path: str, keep_topics: set[str], allow_truncated: bool,
         keep_known: bool = True, streaming: Streaming | None = None) -> Scan:
    """Read the file once; keep the messages of ``keep_topics`` (and, with ``keep_known``, of
    every channel whose schema the adapter reads), decoded as ``streaming`` says (None: only
    the fixed ROS 2 layouts)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel as RChannel
    from mcap.records import Footer, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError

    lfs = lfs_pointer_error(path)
    if lfs is not None:
        raise lfs
    out = Scan(path)
    keep: dict[int, bool] = {}
    seen_footer = False
    try:
        for rec in iter_records(path):
            if isinstance(rec, Message):
                ch = out.channels.get(rec.channel_id)
                if ch is None:
                    raise InputError(f"message on unknown channel id {rec.channel_id}",
                                     file=path)
                out.counts[ch.id] = out.counts.get(ch.id, 0) + 1
                cols = out.columns.get(ch.id)
                if cols is not None:
                    cols.add(rec.log_time, rec.data)
                elif keep[ch.id]:
                    out.messages.setdefault(ch.id, []).append((rec.log_time, rec.data))
            elif isinstance(rec, RChannel):
                ch = Channel(rec.id, rec.topic, rec.message_encoding, rec.schema_id)
                out.channels[rec.id] = ch
                schema = base_name(out.schema_name(ch))
                keep[rec.id] = (rec.topic in keep_topics or (
                    keep_known and schema in KNOWN_SCHEMAS))
                if keep[rec.id] and rec.id not in out.columns:  # (chunks repeat it)
                    _open_decoder(out, ch, schema, streaming, keep_topics)
            elif isinstance(rec, Schema):
                out.schemas[rec.id] = rec
            elif isinstance(rec, Metadata):
                if rec.name == CLIP_RECORD and CLIP_RECORD in out.metadata:
                    _metadata_of([(CLIP_RECORD, {})] * 2, path)  # raises
                out.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Footer):
                seen_footer = True
    except InputError:
        raise
    except FileNotFoundError as exc:
        raise InputError("MCAP file does not exist", file=path) from exc
    except (McapError, CRCValidationError, struct.error, EOFError, ValueError, OSError,
            UnicodeDecodeError, RuntimeError) as exc:
        out.truncated = f"{type(exc).__name__}: {exc}".rstrip(": ")
    except Exception as exc:  # noqa: BLE001 - whole-file zstd/lz4 stream errors
        if type(exc).__module__.split(".")[0] not in ("zstandard", "lz4", "_lz4"):
            raise
        out.truncated = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if out.truncated is None and not seen_footer:
        out.truncated = "no footer record"
    if out.truncated is not None and not allow_truncated:
        raise InputError(f"truncated or corrupt MCAP file ({out.truncated}); the reader option "
                         f"allow_truncated=true keeps the messages before the damage", file=path)
    return out


def _open_decoder(out: Scan, ch: Channel, schema: str, streaming: Streaming | None,
                  asked: set[str]) -> None:
    """Decode ``ch`` during the pass (into ``out.columns``) when its layout is fixed or
    ``streaming`` wants it."""
    record = out.schemas.get(ch.schema_id)
    cols: Any = None
    if is_column_schema(ch.message_encoding, schema):
        cols = open_channel(out.path, ch, record, schema)
    if cols is None and streaming is not None and streaming.wants(ch.topic, schema, asked):
        cols = StreamedChannel(out.path, ch, record, schema, streaming.label_keys)
    if cols is not None:
        out.columns[ch.id] = cols


def summary_scan(path: str) -> Scan | None:
    """Channels, schemas, message counts and metadata from the summary section, without the
    messages; None for a file without a usable summary (or a whole-file compressed one)."""
    if path.endswith(MCAP_SUFFIXES[1:]):
        return None
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None or not summary.channels:
                return None
            out = Scan(path)
            out.schemas = dict(summary.schemas)
            for cid, ch in summary.channels.items():
                out.channels[cid] = Channel(cid, ch.topic, ch.message_encoding, ch.schema_id)
            if summary.statistics is not None:
                out.counts = dict(summary.statistics.channel_message_counts)
            if summary.metadata_indexes:  # (else the full pass sees any metadata, and the
                # caller re-plans if the choice changes)
                out.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception:  # noqa: BLE001 - damaged summaries: the full pass reports the damage
        return None
    return out


def read_metadata(path: str) -> dict[str, dict[str, str]]:
    """The file's metadata records: through the summary's metadata index when there is one,
    else (no summary, or a summary without that index) by a scan of the whole file."""
    from mcap.records import Metadata

    lfs = lfs_pointer_error(path)
    if lfs is not None:
        raise lfs
    if not path.endswith(MCAP_SUFFIXES[1:]):
        from mcap.reader import make_reader
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.metadata_indexes:
                return _metadata_of([(m.name, dict(m.metadata))
                                     for m in reader.iter_metadata()], path)
    from mcap.stream_reader import StreamReader

    records = []
    with open_mcap(path) as fh:  # chunks are skipped, not decompressed: metadata lies outside
        records = [(rec.name, dict(rec.metadata)) for rec in
                   StreamReader(fh, emit_chunks=True).records if isinstance(rec, Metadata)]
    return _metadata_of(records, path)


def _metadata_of(records: list[tuple[str, dict[str, str]]], path: str) -> dict[str, dict]:
    """Metadata records by name; two clip records in one file are an error."""
    names = [name for name, _ in records]
    if names.count(CLIP_RECORD) > 1:
        raise InputError(f"{names.count(CLIP_RECORD)} '{CLIP_RECORD}' metadata records: one "
                         f"file holds one clip (which record is meant cannot be told)",
                         file=path, field=CLIP_RECORD)
    return dict(records)


def clip_id_from_metadata(meta: dict[str, dict[str, str]]) -> str | None:
    rec = meta.get(CLIP_RECORD) or {}
    return rec.get("clip_id") or None


def stem(path: Path) -> str:
    """The file name without its MCAP suffix (``a.mcap.zstd`` → ``a``)."""
    name = path.name
    for suf in sorted(MCAP_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return name[: -len(suf)]
    return path.stem
