"""Writing a run's MCAP log (docs/logs.md): JSON and raw channels with their schemas.

Topic = Zenoh key; ``log_time`` = run epoch + simulation time (ns); JSON channels use
``message_encoding: json`` with ``jsonschema`` schemas named ``uavlink.<Type>``. Files are
chunked and zstd-compressed; the summary and indexes are written on close. A guarded fast
path (:func:`fast_path_refusal`) writes messages straight into mcap's private writer state,
byte for byte as ``Writer.add_message`` would.
"""

from __future__ import annotations

import importlib.metadata
import io
import itertools
import json
import struct
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, IndexType, Writer

from uavlink import __version__
from uavlink.bus.messages import encode, schema_bytes, schema_name

__all__ = [
    "MCAP_FAST_PATH_VERSIONS",
    "LogWriter",
    "end_chunk",
    "fast_path_refusal",
    "mcap_version",
    "run_metadata",
    "sim_time_ns",
]


def sim_time_ns(t_s: float) -> int:
    """Simulation seconds → integer nanoseconds (rounded, not truncated)."""
    return round(t_s * 1e9)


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
        self._metadata: dict[str, dict[str, str]] = {}
        self.message_count = 0
        self._closed = False
        self._fast: Any
        self._fast_many: Any
        self._fast, self._fast_many = self._fast_path() if fast else (None, None)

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
        name = schema_name(payload_type)
        known = self._schemas.get(name)  # the schema's JSON only for a new one (~0.4 ms)
        return (
            known
            if known is not None
            else self.schema(name, "jsonschema", schema_bytes(payload_type))
        )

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

    def _fast_path(self) -> tuple[Any, Any]:
        """``Writer.add_message`` without its per-field record building, for one message
        and for many of one log time; (None, None) where it cannot be used.

        The mcap writer builds every Message record field by field (about 9 µs a message
        in Python); this packs the record header with one ``struct`` call into the open
        chunk and keeps the writer's statistics, message indexes and chunking exactly as
        ``add_message`` does. It uses the writer's private state, so it is used only where
        :func:`fast_path_refusal` accepts the installed mcap and this writer.
        """
        writer = self._writer
        if fast_path_refusal(writer, mcap_version()) is not None:
            return None, None
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        builder = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        finalize = writer._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        chunk_size: int = writer._Writer__chunk_size  # type: ignore[attr-defined]
        header, header_size = _MESSAGE_HEADER.pack, _MESSAGE_HEADER.size
        counts = stats.channel_message_counts

        def add_many(
            channel_ids: Sequence[int],
            log_time: int,
            publish_time: int,
            datas: Sequence[bytes],
            seqs: Sequence[int],
        ) -> None:
            """``add_message`` for each message in turn, all of one log and publish time:
            the statistics updated once, each chunk's records written with one call, and
            the chunk ended after the record that fills it, as the writer's own test
            (``__maybe_finalize_chunk``) ends it."""
            n = len(datas)
            if n == 0:
                return
            if stats.message_count == 0 or log_time < stats.message_start_time:
                stats.message_start_time = log_time
            if log_time > stats.message_end_time:  # noqa: PLR1730
                stats.message_end_time = log_time
            stats.message_count += n
            indices = builder.message_indices
            i = 0
            while i < n:  # one pass per chunk: the chunk ends after the record that fills it
                if builder.num_messages == 0 or log_time < builder.message_start_time:
                    builder.message_start_time = log_time
                if log_time > builder.message_end_time:  # noqa: PLR1730
                    builder.message_end_time = log_time
                buffer = builder.record_writer._buffer
                position = buffer.tell()
                first = i
                parts = []
                while i < n:
                    channel_id, data = channel_ids[i], datas[i]
                    counts[channel_id] += 1
                    index = indices.get(channel_id)
                    if index is None:
                        index = indices[channel_id] = _PackedMessageIndex(
                            channel_id=channel_id, records=[]
                        )
                    index.records.append((log_time, position))
                    parts.append(
                        header(
                            _OPCODE_MESSAGE,
                            22 + len(data),
                            channel_id,
                            seqs[i],
                            log_time,
                            publish_time,
                        )
                    )
                    parts.append(data)
                    position += header_size + len(data)
                    i += 1
                    if position > chunk_size:
                        break
                builder.num_messages += i - first
                buffer.write(b"".join(parts))
                if position > chunk_size:
                    finalize()  # tests it again and ends the chunk

        def add(channel_id: int, log_time: int, publish_time: int, data: bytes, seq: int) -> None:
            add_many((channel_id,), log_time, publish_time, (data,), (seq,))

        return add, add_many

    def write_raw(
        self, channel_id: int, t_s: float, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """One message of simulation time ``t_s`` on a registered channel."""
        log_time = self.epoch_ns + sim_time_ns(t_s)
        self.write_message(
            channel_id, log_time, log_time if publish_time_ns is None else publish_time_ns, data
        )

    def write_many(self, channel_ids: Sequence[int], t_s: float, payloads: Sequence[bytes]) -> None:
        """Messages of one simulation time ``t_s``, ``payloads[i]`` on the registered channel
        ``channel_ids[i]``, in that order: what :meth:`write_raw` does for each, the same
        bytes, in one pass (the batch engine logs each tick so)."""
        if len(channel_ids) != len(payloads):
            raise ValueError("write_many: one channel id per payload")
        log_time = self.epoch_ns + sim_time_ns(t_s)
        if self._fast_many is None:
            for channel_id, data in zip(channel_ids, payloads, strict=True):
                self.write_message(channel_id, log_time, log_time, data)
            return
        sequence = self._sequence
        seqs = []
        for channel_id in channel_ids:
            seq = sequence.get(channel_id, 0)
            sequence[channel_id] = seq + 1
            seqs.append(seq)
        self.message_count += len(payloads)
        self._fast_many(channel_ids, log_time, log_time, payloads, seqs)

    def write(self, topic: str, payload: msgspec.Struct, t_s: float) -> None:
        """Encode ``payload`` as JSON on ``topic`` at simulation time ``t_s``."""
        self.write_raw(self.channel(topic, type(payload)), t_s, encode(payload))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=values)
        self._metadata.setdefault(name, dict(values))

    def metadata_of(self, name: str) -> dict[str, str]:
        """The first metadata record named ``name`` written (empty if none), as a reader
        of this log sees it."""
        return self._metadata.get(name, {})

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
