"""The tolerant MCAP record reader behind :mod:`uavlink.log.reader` (docs/logs.md, "Damaged logs").

It does not trust the summary: :class:`LogFile` walks the data section record by record
(pass 1: schemas, channels, metadata, attachments, where each chunk is), checks every
chunk's CRC as it decompresses it (pass 2: the messages, in log-time order), and turns
what it could not read into plain sentences (``problems``) and :class:`LostSpan` s. A log
whose writer was killed (no summary, a half-written last chunk) or whose bytes were
damaged in the middle still reads.
"""

from __future__ import annotations

import contextlib
import heapq
import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavlink.log.layout import run_epoch_ns

__all__ = ["AttachmentInfo", "ChannelInfo", "LogFile", "LostSpan", "RawMessage", "open_log"]

# A message as read: (log time, publish time, channel id, sequence, data).
RawMessage = tuple[int, int, int, int, bytes]


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """A channel and its schema (``schema_name`` "" when it has none)."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    """An attachment (e.g. the MAVLink dialect XML of a recorded swarm)."""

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


class LogFile:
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
    def resolve(self, cid: int) -> ChannelInfo | None:
        info = self.channels.get(cid)
        if info is None and cid in self.channel_records:
            topic, encoding, sid, meta = self.channel_records[cid]
            name, schema_encoding, data = self.schemas.get(sid, ("", "", b""))
            info = ChannelInfo(cid, topic, encoding, name, schema_encoding, data, meta)
            self.channels[cid] = info
        return info

    def _load(self, block: _Block) -> list[RawMessage]:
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
        out: list[RawMessage] = []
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

    def _chunk_lost(self, block: _Block, why: str) -> list[RawMessage]:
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
        return run_epoch_ns(self.metadata)

    def time_text(self, ns: int | None) -> str:
        if ns is None:
            return "t=?"
        epoch = self.epoch_ns()
        if epoch is not None:
            return f"t={(ns - epoch) / 1e9:.3f} s"
        return f"log time {ns / 1e9:.3f} s"

    def span_text(self, start: int, end: int) -> str:
        return f"{self.time_text(start)} to {self.time_text(end).removeprefix('t=')}"

    def messages(self) -> Iterator[RawMessage]:
        """Messages of all intact blocks in log-time order (ties: file order)."""
        blocks = sorted(self.blocks, key=lambda b: (b.start_ns, b.offset))
        heap: list[tuple[int, int, int, RawMessage]] = []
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


@contextlib.contextmanager
def open_log(path: str | Path) -> Iterator[LogFile]:
    """The log at ``path`` mapped into memory, its structure walked (pass 1); unmapped after."""
    with open(path, "rb") as stream:
        size = Path(path).stat().st_size
        buf = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        try:
            yield LogFile(buf, size)
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()
