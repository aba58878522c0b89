"""MCAP logs (docs/logs.md): a writer for JSON/raw channels with schemas, and a tolerant reader.

Topic = Zenoh key; ``log_time`` = run epoch + simulation time (ns); JSON channels use
``message_encoding: json`` with ``jsonschema`` schemas named ``uavlink.<Type>``. Files are
chunked and zstd-compressed; the summary and indexes are written on close.

The reader does not trust the summary: it walks the data section record by record, checks
every chunk's CRC, and yields every message of every intact chunk. A log whose writer was
killed (no summary, a half-written last chunk) or whose bytes were damaged in the middle
still reads; :func:`scan_log` says plainly what was lost (see ``docs/logs.md``).
"""

from __future__ import annotations

import heapq
import importlib.metadata
import io
import itertools
import json
import mmap
import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, IndexType, Writer

from uavlink import __version__
from uavlink.bus.messages import PAYLOAD_TYPES, encode, schema_bytes, schema_name

__all__ = [
    "MCAP_FAST_PATH_VERSIONS",
    "RUN_METADATA",
    "AttachmentInfo",
    "ChannelInfo",
    "LogError",
    "LogMessage",
    "LogScan",
    "LogWriter",
    "LostSpan",
    "end_chunk",
    "fast_path_refusal",
    "mcap_version",
    "payload_type",
    "read_attachments",
    "read_messages",
    "read_metadata",
    "read_run_metadata",
    "run_metadata",
    "scan_log",
    "sim_time_ns",
]

RUN_METADATA = "uavlink.run"
_TYPES_BY_NAME = {schema_name(t): t for t in PAYLOAD_TYPES}


def sim_time_ns(t_s: float) -> int:
    """Simulation seconds → integer nanoseconds (rounded, not truncated)."""
    return round(t_s * 1e9)


# -- writing ----------------------------------------------------------------------------


def end_chunk(writer: Writer) -> None:
    """Finish the open chunk (if it holds messages) and flush the file to the OS.

    mcap ≥ 1.3 has the public ``Writer.flush()``; older releases only have the private,
    name-mangled ``__finalize_chunk`` (used as a fallback). Not an fsync: a killed process
    loses nothing written here, a power cut may.
    """
    flush = getattr(writer, "flush", None)
    if flush is not None:
        flush()
        return
    writer._Writer__finalize_chunk()  # type: ignore[attr-defined]  # mcap < 1.3
    writer._Writer__flush()  # type: ignore[attr-defined]


# The releases of mcap whose private writer state the fast path of LogWriter writes into:
# [low, high), the same range as the ``mcap`` requirement in pyproject.toml (a test checks
# both agree and that, on the installed release, the fast path writes the same bytes as
# ``Writer.add_message``). Any other release writes through ``add_message``.
MCAP_FAST_PATH_VERSIONS: tuple[tuple[int, int], tuple[int, int]] = ((1, 2), (1, 7))

# Message record: opcode, content length, channel id, sequence, log time, publish time.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_INDEX_HEADER = struct.Struct("<HI")
_OPCODE_MESSAGE = 0x05
# The private attributes the fast path reads or writes (all of them name-mangled).
_WRITER_STATE = ("statistics", "chunk_builder", "maybe_finalize_chunk", "chunk_size")
_STATISTICS_FIELDS = ("message_count", "message_start_time", "message_end_time")
_BUILDER_FIELDS = ("num_messages", "message_start_time", "message_end_time")


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex record that writes its entries with one ``struct`` call (mcap's
    writes two fields per entry, a few µs per message at the end of each chunk). Same
    bytes."""

    def write(self, stream: Any) -> None:
        n = len(self.records)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(_INDEX_HEADER.pack(self.channel_id, 16 * n))
        stream.write(struct.pack(f"<{2 * n}Q", *itertools.chain.from_iterable(self.records)))
        stream.finish_record()


def mcap_version() -> tuple[int, int] | None:
    """(major, minor) of the installed ``mcap`` distribution, None if unknown."""
    try:
        text = importlib.metadata.version("mcap")
    except importlib.metadata.PackageNotFoundError:
        return None
    parts = text.split(".")
    if len(parts) < 2 or not parts[0].isdigit() or not parts[1].isdigit():
        return None
    return int(parts[0]), int(parts[1])


def fast_path_refusal(writer: Any, version: tuple[int, int] | None) -> str | None:
    """Why :class:`LogWriter`'s fast path cannot write into ``writer``; None if it can.

    It can if ``version`` (of mcap) is in :data:`MCAP_FAST_PATH_VERSIONS` and ``writer``
    has the private state the fast path uses, of the types it expects: a chunked writer
    with its statistics, chunk builder (message indexes, times, a ``BytesIO`` record
    buffer), chunk-size limit and chunk-finalising method.
    """
    low, high = MCAP_FAST_PATH_VERSIONS
    if version is None or not low <= version < high:
        return f"mcap {version} is not in [{low}, {high})"
    state = {name: getattr(writer, f"_Writer__{name}", None) for name in _WRITER_STATE}
    missing = [name for name, value in state.items() if value is None]
    if missing:
        return f"the mcap writer has no private {', '.join(missing)}"
    stats, builder = state["statistics"], state["chunk_builder"]
    if not isinstance(state["chunk_size"], int) or not callable(state["maybe_finalize_chunk"]):
        return "the mcap writer's chunk size or chunk finaliser is not what it was"
    if not isinstance(stats, Statistics) or not isinstance(
        getattr(stats, "channel_message_counts", None), defaultdict
    ):
        return "the mcap writer's statistics are not what they were"
    if not all(isinstance(getattr(stats, f, None), int) for f in _STATISTICS_FIELDS):
        return "the mcap writer's statistics are not what they were"
    if not all(isinstance(getattr(builder, f, None), int) for f in _BUILDER_FIELDS):
        return "the mcap chunk builder is not what it was"
    if not isinstance(getattr(builder, "message_indices", None), dict):
        return "the mcap chunk builder has no message index table"
    if not isinstance(
        getattr(getattr(builder, "record_writer", None), "_buffer", None), io.BytesIO
    ):
        return "the mcap chunk builder has no BytesIO record buffer"
    if not getattr(writer, "_Writer__index_types", IndexType.NONE) & IndexType.MESSAGE:
        return "the mcap writer does not write message indexes"
    if Opcode.MESSAGE != _OPCODE_MESSAGE:
        return "mcap's Message opcode is not 0x05"
    return None


class LogWriter:
    """Writes one run's MCAP file. Channels are registered on first use of a topic.

    ``epoch_ns`` is added to every simulation time to make ``log_time``; it is recorded in
    the ``uavlink.run`` metadata. ``chunk_size`` (bytes, uncompressed) and :meth:`flush`
    bound what a crash can lose. MCAP ``sequence`` counts per channel from 0.

    Messages go through a fast path that writes into mcap's private writer state when
    :func:`fast_path_refusal` finds it as expected (``fast=False``: never), else through
    ``Writer.add_message``; the file's bytes are the same either way. :attr:`fast_path`
    says which is in use.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        epoch_ns: int | None = None,
        chunk_size: int = 256 * 1024,
        fast: bool = True,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.epoch_ns = time.time_ns() if epoch_ns is None else epoch_ns
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"uavlink {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.message_count = 0
        self._closed = False
        self._fast = self._fast_path() if fast else None

    @property
    def fast_path(self) -> bool:
        """True if messages bypass ``Writer.add_message`` (see :func:`fast_path_refusal`)."""
        return self._fast is not None

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        """Id of a schema, registered on first use of ``name``."""
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding=encoding, data=data
            )
        return self._schemas[name]

    def _schema_id(self, payload_type: type[msgspec.Struct]) -> int:
        return self.schema(schema_name(payload_type), "jsonschema", schema_bytes(payload_type))

    def channel(self, topic: str, payload_type: type[msgspec.Struct]) -> int:
        """Channel id of a JSON topic carrying ``payload_type``."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self.register_channel(topic, "json", self._schema_id(payload_type))
        return channel_id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int = 0,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Register a channel of any encoding (``schema_id`` 0: no schema)."""
        if topic in self._channels:
            raise ValueError(f"channel {topic!r} is already registered")
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels[topic] = channel_id
        return channel_id

    def channel_id(self, topic: str) -> int | None:
        return self._channels.get(topic)

    def write_message(
        self, channel_id: int, log_time_ns: int, publish_time_ns: int, data: bytes
    ) -> None:
        """One message with absolute times (ns) on a registered channel."""
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self.message_count += 1
        if self._fast is not None:
            self._fast(channel_id, log_time_ns, publish_time_ns, data, seq)
            return
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=publish_time_ns,
            sequence=seq,
        )

    def _fast_path(self) -> Any:
        """``Writer.add_message`` without its per-field record building, or None.

        The mcap writer builds every Message record field by field (about 9 µs a message
        in Python); this packs the record header with one ``struct`` call into the open
        chunk and keeps the writer's statistics, message indexes and chunking exactly as
        ``add_message`` does. It uses the writer's private state, so it is used only where
        :func:`fast_path_refusal` accepts the installed mcap and this writer.
        """
        writer = self._writer
        if fast_path_refusal(writer, mcap_version()) is not None:
            return None
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        builder = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        finalize = writer._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        chunk_size: int = writer._Writer__chunk_size  # type: ignore[attr-defined]
        header = _MESSAGE_HEADER.pack
        counts = stats.channel_message_counts

        def add(channel_id: int, log_time: int, publish_time: int, data: bytes, seq: int) -> None:
            if stats.message_count == 0 or log_time < stats.message_start_time:
                stats.message_start_time = log_time
            if log_time > stats.message_end_time:  # noqa: PLR1730 (cheaper than max() here)
                stats.message_end_time = log_time
            counts[channel_id] += 1
            stats.message_count += 1
            if builder.num_messages == 0 or log_time < builder.message_start_time:
                builder.message_start_time = log_time
            if log_time > builder.message_end_time:  # noqa: PLR1730
                builder.message_end_time = log_time
            index = builder.message_indices.get(channel_id)
            if index is None:
                index = builder.message_indices[channel_id] = _PackedMessageIndex(
                    channel_id=channel_id, records=[]
                )
            buffer = builder.record_writer._buffer
            index.records.append((log_time, buffer.tell()))
            builder.num_messages += 1
            buffer.write(
                header(_OPCODE_MESSAGE, 22 + len(data), channel_id, seq, log_time, publish_time)
            )
            buffer.write(data)
            if buffer.tell() > chunk_size:  # the writer's own test (__maybe_finalize_chunk)
                finalize()  # tests it again and ends the chunk

        return add

    def write_raw(
        self, channel_id: int, t_s: float, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """One message of simulation time ``t_s`` on a registered channel."""
        log_time = self.epoch_ns + sim_time_ns(t_s)
        self.write_message(
            channel_id, log_time, log_time if publish_time_ns is None else publish_time_ns, data
        )

    def write(self, topic: str, payload: msgspec.Struct, t_s: float) -> None:
        """Encode ``payload`` as JSON on ``topic`` at simulation time ``t_s``."""
        self.write_raw(self.channel(topic, type(payload)), t_s, encode(payload))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=values)

    def attachment(
        self, name: str, media_type: str, data: bytes, *, create_time_ns: int | None = None
    ) -> None:
        """An attachment logged at the run's epoch, created now (or at ``create_time_ns``)."""
        self._writer.add_attachment(
            create_time=time.time_ns() if create_time_ns is None else create_time_ns,
            log_time=self.epoch_ns,
            name=name,
            media_type=media_type,
            data=data,
        )

    def flush(self) -> None:
        """End the open chunk and hand everything to the OS (see :func:`end_chunk`)."""
        if not self._closed:
            end_chunk(self._writer)

    @property
    def bytes_written(self) -> int:
        return self._stream.tell()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._stream.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_metadata(
    *,
    scenario_name: str,
    scenario_text: str,
    seed: int,
    engine: str,
    swarm: str,
    epoch_ns: int,
    **extra: Any,
) -> dict[str, str]:
    """The ``uavlink.run`` metadata record (all values strings, as MCAP requires)."""
    values = {
        "scenario": scenario_name,
        "scenario_text": scenario_text,
        "seed": str(seed),
        "engine": engine,
        "swarm": swarm,
        "software_version": __version__,
        "epoch_ns": str(epoch_ns),
    }
    values.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in extra.items()})
    return values


# -- reading ----------------------------------------------------------------------------


class LogError(ValueError):
    """The file is not an MCAP log at all (nothing in it could be recognised)."""


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    sequence: int = 0
    message_encoding: str = ""


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    name: str
    media_type: str
    log_time_ns: int
    create_time_ns: int
    data: bytes


@dataclass(frozen=True, slots=True)
class LostSpan:
    """Messages that could not be read: log times ``start_ns``..``end_ns`` (None: unknown)."""

    start_ns: int | None
    end_ns: int | None
    messages: int | None  # None: the count is unknown
    where: str


@dataclass
class LogScan:
    """What :func:`scan_log` found: readable content, and what was lost and where.

    ``complete`` is True for a file that was closed properly and has no damage.
    ``lost_after_ns`` is set when the end of the recording is missing (killed writer or a
    truncated file): nothing logged after that log time could be read.
    """

    path: Path
    size_bytes: int
    complete: bool = False
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)
    chunks: int = 0
    chunks_lost: int = 0
    lost: list[LostSpan] = field(default_factory=list)
    lost_after_ns: int | None = None
    problems: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(self.message_counts.values())

    @property
    def messages_lost(self) -> int:
        """Messages known to be lost (from indexes and the summary; a lower bound)."""
        return sum(span.messages or 0 for span in self.lost)

    @property
    def ok(self) -> bool:
        return not self.problems


_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT = 0x06, 0x07, 0x08, 0x09
_OP_METADATA, _OP_STATISTICS, _OP_DATA_END = 0x0C, 0x0B, 0x0F
_KNOWN_OPCODES = frozenset(range(0x01, 0x10))
_RECORD_NAMES = {
    _OP_CHUNK: "chunk",
    _OP_MESSAGE_INDEX: "message index",
    _OP_MESSAGE: "message",
    _OP_ATTACHMENT: "attachment",
    _OP_METADATA: "metadata record",
    _OP_SCHEMA: "schema record",
    _OP_CHANNEL: "channel record",
}
_FOOTER_RECORD = 1 + 8 + 20
_MAX_CHUNK_BYTES = 1 << 30
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class _Cursor:
    """Little-endian MCAP primitives over a bytes-like object (raises on overrun)."""

    def __init__(self, buf: Any, pos: int, end: int) -> None:
        self.buf, self.pos, self.end = buf, pos, end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise ValueError("record overruns its length")
        out = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        end = self.pos + self.u32()
        out: dict[str, str] = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


@dataclass
class _Block:
    """A chunk (or a message outside chunks) found in the data section."""

    offset: int
    end: int
    start_ns: int
    end_ns: int
    compression: str = ""
    uncompressed_size: int = 0
    crc: int = 0
    data_start: int = 0
    data_end: int = 0
    is_chunk: bool = True
    indexed: int | None = None  # messages listed by the message indexes after the chunk


class _LogFile:
    """One pass over a log's structure (pass 1), then its messages (pass 2)."""

    def __init__(self, buf: Any, size: int) -> None:
        self.buf, self.size = buf, size
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channel_records: dict[int, tuple[str, str, int, dict[str, str]]] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.attachments: list[tuple[int, int, str]] = []  # record offset, end, name
        self.blocks: list[_Block] = []
        self.chunk_offsets: list[int] = []  # from the summary's chunk indexes
        self.stats_counts: dict[int, int] | None = None
        self.problems: list[str] = []
        self.lost: list[LostSpan] = []
        self.footer_ok = self.magic_ok = self.data_end_seen = False
        self.truncated: tuple[int, str, int, int, int | None] | None = None
        self.counts: dict[int, int] = {}
        self.last_ns: int | None = None
        self.first_ns: int | None = None
        self.unresolved: dict[int, int] = {}
        self.tail_lost = False  # the end of the recording could not be read
        self._read_footer()
        self._walk()

    # pass 1 ------------------------------------------------------------------------
    def _read_footer(self) -> None:
        buf, size = self.buf, self.size
        footer_at = size - 8 - _FOOTER_RECORD
        if footer_at < 8 or bytes(buf[size - 8 : size]) != _MAGIC or buf[footer_at] != _OP_FOOTER:
            return
        cur = _Cursor(buf, footer_at + 9, footer_at + _FOOTER_RECORD)
        summary_start, _offsets_start, crc = cur.u64(), cur.u64(), cur.u32()
        if summary_start == 0:
            self.footer_ok = True
            return
        if not 8 <= summary_start <= footer_at:
            return
        computed = zlib.crc32(bytes(buf[summary_start : footer_at + 1 + 8 + 16]))
        if crc not in (0, computed):
            self.problems.append("the summary's CRC does not match: summary ignored")
            return
        self.footer_ok = True
        pos = summary_start
        try:
            while pos < footer_at:
                opcode, length = buf[pos], int.from_bytes(buf[pos + 1 : pos + 9], "little")
                body = _Cursor(buf, pos + 9, pos + 9 + length)
                if opcode == _OP_SCHEMA:
                    self._schema(body)
                elif opcode == _OP_CHANNEL:
                    self._channel(body)
                elif opcode == _OP_CHUNK_INDEX:
                    body.u64(), body.u64()
                    self.chunk_offsets.append(body.u64())
                elif opcode == _OP_STATISTICS:
                    body.take(8 + 2 + 4 * 4 + 16)
                    end = body.pos + body.u32()
                    self.stats_counts = {}
                    while body.pos < end:
                        cid = body.u16()
                        self.stats_counts[cid] = body.u64()
                pos += 9 + length
        except (ValueError, UnicodeDecodeError):
            self.problems.append(f"the summary is unreadable at byte {pos}: partly ignored")
        self.chunk_offsets.sort()

    def _schema(self, cur: _Cursor) -> None:
        sid = cur.u16()
        name, encoding = cur.string(), cur.string()
        self.schemas.setdefault(sid, (name, encoding, cur.take(cur.u32())))

    def _channel(self, cur: _Cursor) -> None:
        cid, sid = cur.u16(), cur.u16()
        topic, encoding = cur.string(), cur.string()
        self.channel_records.setdefault(cid, (topic, encoding, sid, cur.string_map()))

    def _chunk_header(self, pos: int, limit: int) -> _Block | None:
        """The chunk record at ``pos`` if its header is self-consistent and fits."""
        try:
            cur = _Cursor(self.buf, pos + 9, limit)
            length = int.from_bytes(self.buf[pos + 1 : pos + 9], "little")
            start, end, usize, crc = cur.u64(), cur.u64(), cur.u64(), cur.u32()
            compression = cur.take(cur.u32()).decode("ascii")
            data_len = cur.u64()
        except (ValueError, UnicodeDecodeError):
            return None
        if compression not in ("", "zstd", "lz4") or start > end or usize > _MAX_CHUNK_BYTES:
            return None
        if 8 * 4 + 4 + 4 + len(compression) != length - data_len or pos + 9 + length > limit:
            return None
        return _Block(
            pos, pos + 9 + length, start, end, compression, usize, crc, cur.pos, cur.pos + data_len
        )

    def _resync(self, start: int) -> int | None:
        """Offset of the next intact-looking chunk at or after ``start``."""
        for offset in self.chunk_offsets:
            if offset >= start and self._chunk_header(offset, self.size) is not None:
                return offset
        pos = start
        while (pos := self.buf.find(b"\x06", pos)) >= 0:
            if self._chunk_header(pos, self.size) is not None:
                return pos
            pos += 1
        return None

    def _walk(self) -> None:
        buf, size = self.buf, self.size
        self.magic_ok = size >= 8 and bytes(buf[:8]) == _MAGIC
        pos: int | None = 8
        if not self.magic_ok:
            self.problems.append("the file does not start with the MCAP magic bytes")
            pos = self._resync(0)
        while pos is not None and pos < size:
            if pos + 9 > size:
                self.truncated = (pos, "record header", size - pos, 9, None)
                return
            opcode, length = buf[pos], int.from_bytes(buf[pos + 1 : pos + 9], "little")
            end = pos + 9 + length
            if opcode not in _KNOWN_OPCODES or (opcode == _OP_HEADER and pos != 8):
                pos = self._skip_garbage(pos, "an invalid record header")
                continue
            if end > size:
                later = self._resync(pos + 1)
                if later is not None:
                    pos = self._skip_garbage(pos, "a record length beyond the file", later)
                    continue
                chunk_start = None
                if opcode == _OP_CHUNK and pos + 17 <= size:
                    chunk_start = int.from_bytes(buf[pos + 9 : pos + 17], "little")
                kind = _RECORD_NAMES.get(opcode, "record")
                self.truncated = (pos, kind, size - pos, 9 + length, chunk_start)
                return
            if opcode in (_OP_FOOTER, _OP_DATA_END):
                self.data_end_seen = True
                return
            try:
                self._record(opcode, pos, end)
            except (ValueError, UnicodeDecodeError) as exc:
                pos = self._skip_garbage(pos, f"an unreadable record ({exc})")
                continue
            pos = end

    def _skip_garbage(self, pos: int, why: str, later: int | None = None) -> int | None:
        later = self._resync(pos + 1) if later is None else later
        if later is None:
            self.problems.append(
                f"bytes {pos}–{self.size} are unreadable ({why} at byte {pos}) and hold no intact chunk"
            )
            self.tail_lost = True
        else:
            before = self.blocks[-1].end_ns if self.blocks else None
            header = self._chunk_header(later, self.size)
            after = header.start_ns if header is not None else None
            self.problems.append(
                f"bytes {pos}–{later} are unreadable ({why} at byte {pos}): messages logged"
                f" between {self.time_text(before)} and {self.time_text(after)} may be lost;"
                " reading resumed at the next intact chunk"
            )
            self.lost.append(LostSpan(before, after, None, f"bytes {pos}–{later}"))
        return later

    def _record(self, opcode: int, pos: int, end: int) -> None:
        body = _Cursor(self.buf, pos + 9, end)
        if opcode == _OP_CHUNK:
            block = self._chunk_header(pos, end)
            if block is None:
                raise ValueError("inconsistent chunk header")
            self.blocks.append(block)
        elif opcode == _OP_MESSAGE_INDEX:
            body.u16()
            if self.blocks and self.blocks[-1].is_chunk:
                last = self.blocks[-1]
                last.indexed = (last.indexed or 0) + body.u32() // 16
        elif opcode == _OP_MESSAGE:
            _cid, _seq, log_time, _pub = _MSG_HEAD.unpack(body.take(_MSG_HEAD.size))
            self.blocks.append(_Block(pos, end, log_time, log_time, is_chunk=False))
        elif opcode == _OP_SCHEMA:
            self._schema(body)
        elif opcode == _OP_CHANNEL:
            self._channel(body)
        elif opcode == _OP_METADATA:
            self.metadata.append((body.string(), body.string_map()))
        elif opcode == _OP_ATTACHMENT:
            body.take(16)
            self.attachments.append((pos, end, body.string()))

    def attachment(self, pos: int, end: int) -> AttachmentInfo:
        cur = _Cursor(self.buf, pos + 9, end)
        log_time, create_time = cur.u64(), cur.u64()
        name, media_type = cur.string(), cur.string()
        return AttachmentInfo(name, media_type, log_time, create_time, cur.take(cur.u64()))

    # pass 2 ------------------------------------------------------------------------
    def _resolve(self, cid: int) -> ChannelInfo | None:
        info = self.channels.get(cid)
        if info is None and cid in self.channel_records:
            topic, encoding, sid, meta = self.channel_records[cid]
            name, schema_encoding, data = self.schemas.get(sid, ("", "", b""))
            info = ChannelInfo(cid, topic, encoding, name, schema_encoding, data, meta)
            self.channels[cid] = info
        return info

    def _load(self, block: _Block) -> list[tuple[int, int, int, int, bytes]]:
        """Messages ``(log, publish, channel, sequence, data)`` of a block, file order."""
        buf = self.buf
        if not block.is_chunk:
            cid, seq, log_time, pub = _MSG_HEAD.unpack_from(buf, block.offset + 9)
            return [(log_time, pub, cid, seq, bytes(buf[block.offset + 9 + 22 : block.end]))]
        raw = bytes(buf[block.data_start : block.data_end])
        try:
            if block.compression == "zstd":
                import zstandard

                records = zstandard.ZstdDecompressor().decompress(
                    raw, max_output_size=block.uncompressed_size
                )
            elif block.compression == "lz4":
                import lz4.frame

                records = lz4.frame.decompress(raw)
            else:
                records = raw
        except ImportError as exc:
            return self._chunk_lost(block, f"cannot decompress {block.compression}: {exc}")
        except Exception as exc:  # zstandard.ZstdError and friends: damaged bytes
            return self._chunk_lost(block, f"{block.compression} data damaged: {exc}")
        if len(records) != block.uncompressed_size:
            return self._chunk_lost(block, "decompressed size differs from its header")
        if block.crc and zlib.crc32(records) != block.crc:
            return self._chunk_lost(block, "CRC mismatch")
        out: list[tuple[int, int, int, int, bytes]] = []
        pos, total = 0, len(records)
        unpack = _MSG_HEAD.unpack_from
        try:
            while pos < total:
                opcode = records[pos]
                end = pos + 9 + int.from_bytes(records[pos + 1 : pos + 9], "little")
                if opcode == _OP_MESSAGE:
                    cid, seq, log_time, pub = unpack(records, pos + 9)
                    out.append((log_time, pub, cid, seq, records[pos + 31 : end]))
                elif opcode == _OP_CHANNEL:
                    self._channel(_Cursor(records, pos + 9, end))
                elif opcode == _OP_SCHEMA:
                    self._schema(_Cursor(records, pos + 9, end))
                pos = end
        except (ValueError, UnicodeDecodeError, struct.error) as exc:
            self.problems.append(f"chunk at byte {block.offset}: bad record inside ({exc})")
        return out

    def _chunk_lost(self, block: _Block, why: str) -> list[tuple[int, int, int, int, bytes]]:
        count = f"{block.indexed} messages" if block.indexed is not None else "its messages"
        self.problems.append(
            f"chunk at byte {block.offset} ({self.span_text(block.start_ns, block.end_ns)})"
            f" is unreadable ({why}): {count} lost"
        )
        self.lost.append(
            LostSpan(block.start_ns, block.end_ns, block.indexed, f"chunk at byte {block.offset}")
        )
        return []

    def epoch_ns(self) -> int | None:
        for name, values in self.metadata:
            if name == RUN_METADATA and values.get("epoch_ns", "").isdigit():
                return int(values["epoch_ns"])
        return None

    def time_text(self, ns: int | None) -> str:
        if ns is None:
            return "t=?"
        epoch = self.epoch_ns()
        if epoch is not None:
            return f"t={(ns - epoch) / 1e9:.3f} s"
        return f"log time {ns / 1e9:.3f} s"

    def span_text(self, start: int, end: int) -> str:
        return f"{self.time_text(start)} to {self.time_text(end).removeprefix('t=')}"

    def messages(self) -> Iterator[tuple[int, int, int, int, bytes]]:
        """Messages of all intact blocks in log-time order (ties: file order)."""
        blocks = sorted(self.blocks, key=lambda b: (b.start_ns, b.offset))
        heap: list[tuple[int, int, int, tuple[int, int, int, int, bytes]]] = []
        for i, block in enumerate(blocks):
            while heap and heap[0][0] < block.start_ns:
                yield heapq.heappop(heap)[3]
            msgs = self._load(block)
            if not msgs:
                continue
            msgs.sort(key=lambda m: m[0])
            next_start = blocks[i + 1].start_ns if i + 1 < len(blocks) else None
            if not heap and (next_start is None or msgs[-1][0] < next_start):
                yield from msgs
            else:
                for j, msg in enumerate(msgs):
                    heapq.heappush(heap, (msg[0], block.offset, j, msg))
        while heap:
            yield heapq.heappop(heap)[3]

    def finish(self) -> None:
        """Turn what pass 2 saw into problems: lost tail, unresolved channels, counts."""
        for cid, n in self.unresolved.items():
            self.problems.append(f"{n} messages on channel {cid} whose definition was lost")
            self.lost.append(LostSpan(None, None, n, f"channel {cid}"))
        if self.stats_counts is not None:
            expected = sum(self.stats_counts.values())
            found = sum(self.counts.values()) + sum(self.unresolved.values())
            known = sum(span.messages or 0 for span in self.lost)
            if found + known < expected:
                missing = expected - found - known
                self.problems.append(
                    f"the summary lists {expected} messages; {missing} more could not be read"
                )
                self.lost.append(LostSpan(None, None, missing, "summary statistics"))
        if self.truncated is not None:
            pos, kind, present, declared, chunk_start = self.truncated
            since = (
                f" (that chunk starts at {self.time_text(chunk_start)})"
                if chunk_start is not None
                else ""
            )
            self.problems.append(
                f"the file ends inside a {kind} at byte {pos} ({present} of {declared} bytes present):"
                f" messages logged after {self.time_text(self.last_ns)} are lost{since}"
            )
            self.tail_lost = True
        elif not self.footer_ok and not self.data_end_seen and self.magic_ok and not self.tail_lost:
            self.problems.append(
                "no summary or footer: the writer did not close the file (killed or crashed?);"
                f" anything logged after {self.time_text(self.last_ns)} is lost"
            )
            self.tail_lost = True
        elif self.tail_lost:
            self.problems.append(f"messages logged after {self.time_text(self.last_ns)} are lost")
        if self.tail_lost:
            self.lost.append(LostSpan(self.last_ns, None, None, "end of the recording"))
        elif not self.footer_ok and self.data_end_seen and not self.problems:
            self.problems.append(
                "the summary and footer after the data section are missing or damaged"
            )


def _open(path: str | Path) -> tuple[Any, Any, int]:
    stream = open(path, "rb")  # noqa: SIM115 (closed by the caller)
    size = Path(path).stat().st_size
    if size == 0:
        return stream, b"", 0
    return stream, mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ), size


def _check_recognised(log: _LogFile, path: str | Path) -> None:
    if not log.magic_ok and not log.blocks:
        raise LogError(f"{path}: not an MCAP log (no MCAP magic, no intact chunk)")


def _iter(path: str | Path, topics: list[str] | None, log: list[_LogFile]) -> Iterator[LogMessage]:
    stream, buf, size = _open(path)
    try:
        lf = _LogFile(buf, size)
        _check_recognised(lf, path)
        log.append(lf)
        wanted = set(topics) if topics is not None else None
        counts, unresolved = lf.counts, lf.unresolved
        pending: list[tuple[int, int, int, int, bytes]] = []
        for msg in lf.messages():
            log_time, pub, cid, seq, data = msg
            info = lf.channels.get(cid) or lf._resolve(cid)
            if info is None:
                pending.append(msg)
                continue
            counts[cid] = counts.get(cid, 0) + 1
            if lf.first_ns is None:
                lf.first_ns = log_time
            if lf.last_ns is None or log_time > lf.last_ns:
                lf.last_ns = log_time
            if wanted is None or info.topic in wanted:
                yield LogMessage(
                    info.topic, info.schema_name, log_time, pub, data, seq, info.message_encoding
                )
        for log_time, pub, cid, seq, data in pending:  # channel defined later in the file
            info = lf._resolve(cid)
            if info is None:
                unresolved[cid] = unresolved.get(cid, 0) + 1
                continue
            counts[cid] = counts.get(cid, 0) + 1
            if wanted is None or info.topic in wanted:
                yield LogMessage(
                    info.topic, info.schema_name, log_time, pub, data, seq, info.message_encoding
                )
        lf.finish()
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        stream.close()


def read_messages(
    path: str | Path, topics: list[str] | None = None, *, problems: list[str] | None = None
) -> Iterator[LogMessage]:
    """Messages of a log in log-time order (all topics, or those listed).

    Damaged logs read too: every message of every intact chunk is yielded. When the
    iteration ends, what was lost is appended to ``problems`` (if given) as sentences;
    :func:`scan_log` gives the full account. Raises :class:`LogError` if the file is not
    an MCAP log at all.
    """
    holder: list[_LogFile] = []
    yield from _iter(path, topics, holder)
    if problems is not None and holder:
        problems.extend(holder[0].problems)


def scan_log(path: str | Path) -> LogScan:
    """Read a whole log and account for it: channels, counts, time span, what was lost."""
    holder: list[_LogFile] = []
    for _ in _iter(path, None, holder):
        pass
    lf = holder[0]
    scan = LogScan(path=Path(path), size_bytes=lf.size)
    for cid in sorted(set(lf.channel_records) | set(lf.counts)):
        info = lf._resolve(cid)
        if info is not None:
            scan.channels[info.topic] = info
            scan.message_counts[info.topic] = scan.message_counts.get(
                info.topic, 0
            ) + lf.counts.get(cid, 0)
    scan.start_ns, scan.end_ns = lf.first_ns, lf.last_ns
    scan.metadata = list(lf.metadata)
    scan.attachments = [name for _, _, name in lf.attachments]
    scan.chunks = sum(b.is_chunk for b in lf.blocks)
    scan.chunks_lost = sum(span.where.startswith("chunk") for span in lf.lost)
    scan.lost = list(lf.lost)
    scan.lost_after_ns = lf.last_ns if lf.tail_lost else None
    scan.problems = list(lf.problems)
    scan.complete = lf.footer_ok and lf.magic_ok and not lf.problems
    return scan


def _structure(path: str | Path) -> tuple[_LogFile, Any, Any]:
    stream, buf, size = _open(path)
    lf = _LogFile(buf, size)
    return lf, stream, buf


def read_run_metadata(path: str | Path) -> dict[str, str]:
    """The ``uavlink.run`` metadata of a log (empty if absent); damaged logs read too."""
    return read_metadata(path).get(RUN_METADATA, {})


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Every metadata record of a log by name (the first of each name)."""
    lf, stream, buf = _structure(path)
    try:
        _check_recognised(lf, path)
        out: dict[str, dict[str, str]] = {}
        for name, values in lf.metadata:
            out.setdefault(name, values)
        return out
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        stream.close()


def read_attachments(path: str | Path) -> list[AttachmentInfo]:
    """The attachments of a log (e.g. the MAVLink dialect of a recorded swarm)."""
    lf, stream, buf = _structure(path)
    try:
        _check_recognised(lf, path)
        return [lf.attachment(start, end) for start, end, _ in lf.attachments]
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
        stream.close()


def payload_type(schema: str) -> type[msgspec.Struct] | None:
    """The payload type of a ``uavlink.<Type>`` schema name."""
    return _TYPES_BY_NAME.get(schema)
