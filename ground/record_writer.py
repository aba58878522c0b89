"""What ``uavlink record`` writes for each sample: its channel, its log time, and the
derived channels (docs/logs.md).

:class:`SampleWriter` takes the Zenoh samples of one recording, one at a time on the
recorder's writer thread: topic = the key without ``uavlink/<swarm>/`` (a log holds one
swarm, named in its metadata; docs/reference/mcap.md); each topic gets a channel on first sight (a JSON
channel with its kind's schema, a raw ``mavlink2`` one for MAVLink frames, ``uavlink.AnyJSON``
or ``raw`` for kinds uavlink does not know). ``log_time`` = epoch + the sample's simulation
time (its 8-byte attachment, else the payload's ``t``, else the last ``clock`` time, else
the wall clock); ``publish_time`` = the wall-clock receive time. A payload failing its
kind's schema is kept raw on ``_invalid/<topic>``; nothing a peer sends raises out of
:meth:`SampleWriter.write` (docs/logs.md "Bad input"). The recorder's process, thread and
flush markers are :mod:`ground.recorder`'s.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from uavlink.bus import records
from uavlink.bus.channels import (
    MAVLINK_KINDS,
    channel_kind,
    is_derived_topic,
    is_logged_topic,
    kinds,
)
from uavlink.bus.keys import parse_key, swarm_prefix
from uavlink.bus.lockstep import ClockFilter
from uavlink.bus.messages import (
    LIMIT,
    Clock,
    Control,
    FormationCommand,
    GroundEvent,
    Obstacles,
    RunLog,
    Status,
    decode,
    schema_bytes,
    schema_name,
)
from uavlink.bus.session import attachment_sim_time_ns
from uavlink.log.foxglove_log import LogLines
from uavlink.log.foxglove_writer import FoxgloveWriter
from uavlink.log.layout import INVALID_PREFIX, clock_metadata
from uavlink.log.mavlink_json import MavlinkJsonWriter, mavlink_channel
from uavlink.log.writer import LogWriter

__all__ = [
    "ANY_JSON_SCHEMA",
    "INVALID_PREFIX",
    "RAW_ENCODING",
    "RecordSummary",
    "SampleWriter",
]

RAW_ENCODING = "raw"  # payloads of unknown kinds that are not JSON
ANY_JSON_SCHEMA = "uavlink.AnyJSON"  # payloads of unknown kinds that are JSON
_ANY_JSON = b'{"$schema": "https://json-schema.org/draft/2020-12/schema", "description": "payload of a key kind uavlink does not know: any JSON value"}'
_log = logging.getLogger("uavlink.recorder")


class _TimeOnly(msgspec.Struct):
    t: float | None = None


_time_decoder = msgspec.json.Decoder(_TimeOnly)
# A simulation time the log can hold: |t| <= LIMIT s (int64 nanoseconds from the epoch).
_MAX_SIM_NS = round(LIMIT * 1e9)


_RECORDS_PREFIX = "records/"  # a process's records of a tick (uavlink.bus.records)

# The kinds whose samples feed the derived channels (SampleWriter._derive).
_DERIVING_KINDS = frozenset((
    "state", "control", "status", "obstacles", "ground/formation", "ground/event", "run/log",
    "mavlink/down", "mavlink/up",
))  # fmt: skip


@dataclass
class RecordSummary:
    """What a recording wrote and refused: the summary line and the uavlink.recording counts."""

    path: Path
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    bytes: int = 0
    stopped_by: str = ""
    error: str | None = None
    writer_cpu_s: float = 0.0  # CPU time of the writer thread (its load: per message)
    # Peer input the recorder could not interpret (docs/logs.md "Bad input"), by key kind:
    # payloads failing their kind's schema (kept raw on ``_invalid/<topic>``), and samples
    # whose handling raised (counted, the writer goes on).
    invalid: Counter[str] = field(default_factory=Counter)
    failed: int = 0
    markers: int = 0  # flush markers of closing publishers (not recorded)
    bad_times: int = 0  # attachment or payload time unusable: fell back to the clock/wall
    clock: dict[str, str] = field(default_factory=dict)  # the clock's final statistics

    def line(self) -> str:
        size = f"{self.bytes / 1e6:.1f} MB" if self.bytes >= 1e5 else f"{self.bytes} bytes"
        bad = ""
        invalid = sum(self.invalid.values())
        if invalid or self.failed:
            bad = f"; bad input: {invalid} invalid payloads kept raw, {self.failed} failed"
        return f"recorded {self.messages} messages on {len(self.topics)} topics, {size}, to {self.path} ({self.stopped_by}){bad}"

    def bad_input(self) -> dict[str, str]:
        """The counters as ``uavlink.recording`` metadata values."""
        return {
            "invalid": str(sum(self.invalid.values())),
            "invalid_by_kind": json.dumps(dict(sorted(self.invalid.items()))),
            "failed": str(self.failed),
            "bad_times": str(self.bad_times),
        }


@dataclass(slots=True)
class _Channel:
    """One topic's channel in the log, and what its samples are checked against."""

    id: int
    kind: str
    sysid: int | None = None
    messages: int = 0
    payload_type: type[msgspec.Struct] | None = None


# what --log-rate decimates: the per-vehicle kinds of every tick
_PER_TICK_KINDS = frozenset(kinds(cadence="tick", per_vehicle=True))


class SampleWriter:
    """The samples of one recording into its log (see the module's docstring).

    ``on_marker(zid, nonce)`` gets the flush markers (``_flush/<zid>``: not recorded);
    ``on_final_tick()``, if given, is called on the first accepted ``clock`` tick with
    ``final: true`` of a clock followed from its start.
    """

    def __init__(
        self,
        log: LogWriter,
        epoch_ns: int,
        swarm: str,
        summary: RecordSummary,
        *,
        on_marker: Callable[[str, bytes], None],
        on_final_tick: Callable[[], None] | None = None,
        log_every: int = 1,
    ) -> None:
        self.log = log
        # uavlink run --log-rate: the per-tick kinds' samples of the ticks (seq) that are
        # multiples of log_every only; the others are counted in decimated, not written
        self.log_every = log_every
        self.decimated = 0
        self.epoch_ns = epoch_ns
        self.summary = summary
        self.clock_filter = ClockFilter(join_late=True)
        self._channels: dict[str, _Channel] = {}
        self._last_clock_ns: int | None = None
        self._marker_prefix = f"{swarm_prefix(swarm)}/_flush/"
        self._prefix_len = len(swarm_prefix(swarm)) + 1  # a key's topic: without uavlink/<swarm>/
        self._on_marker = on_marker
        self._on_final_tick = on_final_tick
        # Derived channels (docs/foxglove.md): Foxglove frames and decoded MAVLink.
        self.foxglove = FoxgloveWriter(log)
        self.mavlink_json = MavlinkJsonWriter(log)
        self.log_lines = LogLines(log)  # foxglove/log, the Log panel's lines
        self.derived_skipped = 0
        self._unlogged: set[str] = set()  # topics of kinds not logged (lockstep reports)
        self._records_roles: dict[str, str] = {}  # records/<role>/<id> topic → its role
        # the log times of the first and the latest sample written since the last flush
        self.unflushed_from_ns: int | None = None
        self.unflushed_to_ns = 0

    def unflushed_span_ns(self) -> int:
        """How much log time the samples written since the last flush span (0: none)."""
        if self.unflushed_from_ns is None:
            return 0
        return self.unflushed_to_ns - self.unflushed_from_ns

    def flushed(self) -> None:
        """The log was flushed: everything written so far is in complete chunks."""
        self.unflushed_from_ns = None

    def topic_counts(self) -> dict[str, int]:
        """Messages written so far, by topic."""
        return {topic: channel.messages for topic, channel in self._channels.items()}

    def _channel(self, topic: str, payload: bytes) -> _Channel:
        parsed = parse_key(topic)
        kind = parsed.kind if parsed is not None else ""
        log = self.log
        entry = channel_kind(kind)
        payload_type = entry.payload if entry is not None else None
        if kind in MAVLINK_KINDS:
            cid = mavlink_channel(log, topic, kind, parsed.sysid if parsed is not None else None)
        elif payload_type is not None:
            schema = log.schema(schema_name(payload_type), "jsonschema", schema_bytes(payload_type))
            cid = log.register_channel(topic, "json", schema)
        else:
            try:
                msgspec.json.decode(payload)
                schema = log.schema(ANY_JSON_SCHEMA, "jsonschema", _ANY_JSON)
                cid = log.register_channel(topic, "json", schema)
            except (msgspec.DecodeError, RecursionError):
                cid = log.register_channel(topic, RAW_ENCODING, 0)
        channel = _Channel(cid, kind, parsed.sysid if parsed is not None else None)
        channel.payload_type = payload_type
        self._channels[topic] = channel
        return channel

    def write(self, sample: Any) -> None:
        """Record one sample; a peer's sample can never raise out of here (it is counted)."""
        try:
            self._write_sample(sample)
        except (MemoryError, OSError):
            raise  # the disk or the machine, not the payload: stop and say so
        except Exception:
            self.summary.failed += 1
            if self.summary.failed == 1:
                _log.warning(
                    "a sample could not be recorded (further ones only counted)", exc_info=True
                )

    def _write_sample(self, sample: Any) -> None:
        # The hot path: one call per recorded sample.
        received_ns = time.time_ns()
        key_expr = str(sample.key_expr)
        topic = key_expr[self._prefix_len :]  # (the subscription is uavlink/<swarm>/**)
        payload = sample.payload.to_bytes()
        channel = self._channels.get(topic)
        if channel is None:
            if key_expr.startswith(self._marker_prefix):
                self._on_marker(key_expr.removeprefix(self._marker_prefix), payload)
                return
            if topic.startswith(_RECORDS_PREFIX):
                self._write_records(topic, payload, attachment_sim_time_ns(sample), received_ns)
                return
            if is_derived_topic(topic):  # written by this recorder from the samples below
                self.derived_skipped += 1
                return
            if topic in self._unlogged or not is_logged_topic(topic):  # the bus's protocol
                self._unlogged.add(topic)
                return
            channel = self._new_channel(topic, payload)
        sim_ns = attachment_sim_time_ns(sample)
        if sim_ns is not None and not -_MAX_SIM_NS <= sim_ns <= _MAX_SIM_NS:
            self.summary.bad_times += 1
            sim_ns = None
        self._write_checked(topic, channel, payload, sim_ns, received_ns)

    def _new_channel(self, topic: str, payload: bytes) -> _Channel:
        channel = self._channel(topic, payload)
        self.summary.topics[topic] = 0
        return channel

    def _write_checked(
        self, topic: str, channel: _Channel, payload: bytes, sim_ns: int | None, received_ns: int
    ) -> None:
        """A sample of a logged topic, checked against its kind's schema (else kept raw)."""
        kind = channel.kind
        if channel.payload_type is not None:
            try:
                msg = decode(payload, channel.payload_type)
            except msgspec.MsgspecError:
                msg = None
            sysid = getattr(msg, "sysid", channel.sysid)
            if msg is None or (channel.sysid is not None and sysid != channel.sysid):
                self._write_invalid(topic, kind, payload, sim_ns, received_ns)
                return
            every = self.log_every
            if every > 1 and kind in _PER_TICK_KINDS and getattr(msg, "seq", 0) % every:
                self.decimated += 1
                return
            if kind == "clock":
                self._on_clock(msg, sim_ns)  # type: ignore[arg-type]
            elif kind == "clock/stats":
                self.summary.clock = clock_metadata(msgspec.structs.asdict(msg))
        self._write_payload(topic, channel, payload, sim_ns, received_ns)

    def _write_payload(
        self, topic: str, channel: _Channel, payload: bytes, sim_ns: int | None, received_ns: int
    ) -> None:
        kind = channel.kind
        if sim_ns is None:
            sim_ns = self._fallback_time_ns(channel, payload, received_ns)
        log_time_ns = self.epoch_ns + sim_ns
        self.log.write_message(channel.id, log_time_ns, received_ns, payload)
        if self.unflushed_from_ns is None:
            self.unflushed_from_ns = log_time_ns
        self.unflushed_to_ns = log_time_ns
        self.summary.messages += 1
        channel.messages += 1
        if kind in _DERIVING_KINDS:
            self._derive(topic, kind, channel.sysid, payload, log_time_ns, received_ns)

    def _write_records(
        self, topic: str, payload: bytes, sim_ns: int | None, received_ns: int
    ) -> None:
        """A process's records of a tick (``records/<role>/<id>``, :mod:`uavlink.bus.records`):
        each written on its ``vehicle/<sysid>/<kind>`` at its own time, checked as a put of
        its own would be; a payload that is not a whole sequence of its role's records is
        kept raw on ``_invalid/<topic>``."""
        role = self._records_roles.get(topic)
        if role is None:
            parsed = parse_key(topic)
            parts = topic.split("/")
            if (
                parsed is None
                or parsed.sysid is not None
                or len(parts) != 3
                or parts[1] not in records.ROLE_KINDS
                or not parts[2].isdigit()
            ):
                self._unlogged.add(topic)  # (seen again: not a kind of records, not logged)
                return
            role = self._records_roles[topic] = parts[1]
        unpacked = records.unpack(payload, role)
        if unpacked is None:
            if sim_ns is not None and not -_MAX_SIM_NS <= sim_ns <= _MAX_SIM_NS:
                sim_ns = None
            self._write_invalid(topic, "records", payload, sim_ns, received_ns)
            return
        channels = self._channels
        for sysid, kind, t_ns, data in unpacked:
            record_topic = f"vehicle/{sysid}/{records.KINDS[kind]}"
            channel = channels.get(record_topic) or self._new_channel(record_topic, data)
            record_ns: int | None = t_ns
            if not -_MAX_SIM_NS <= t_ns <= _MAX_SIM_NS:
                self.summary.bad_times += 1
                record_ns = None
            self._write_checked(record_topic, channel, data, record_ns, received_ns)

    def _write_invalid(
        self, topic: str, kind: str, payload: bytes, sim_ns: int | None, received_ns: int
    ) -> None:
        """A payload failing its kind's schema (or naming another vehicle than its key):
        kept as raw bytes on ``_invalid/<topic>``, so the typed channel stays valid."""
        self.summary.invalid[kind] += 1
        raw_topic = INVALID_PREFIX + topic
        channel = self._channels.get(raw_topic)
        if channel is None:
            metadata = {"topic": topic, "reason": f"payload fails the schema of {kind!r}"}
            cid = self.log.register_channel(raw_topic, RAW_ENCODING, 0, metadata)
            channel = self._channels[raw_topic] = _Channel(cid, "")
            self.summary.topics[raw_topic] = 0
        if sim_ns is None:
            sim_ns = (
                self._last_clock_ns
                if self._last_clock_ns is not None
                else received_ns - self.epoch_ns
            )
        self.log.write_message(channel.id, self.epoch_ns + sim_ns, received_ns, payload)
        self.summary.messages += 1
        channel.messages += 1

    def _derive(
        self,
        topic: str,
        kind: str,
        sysid: int | None,
        payload: bytes,
        log_time_ns: int,
        received_ns: int,
    ) -> None:
        """Feed the derived channels: Foxglove frames from state/control/obstacles/formation,
        decoded JSON from raw MAVLink, the Log panel's lines from STATUSTEXT, status, the
        ground station's events and commands and the launcher's warnings. A payload that
        does not decode derives nothing."""
        lines = self.log_lines
        try:
            if kind == "state":
                if sysid is not None:
                    self.foxglove.state_payload(sysid, (log_time_ns - self.epoch_ns) / 1e9, payload)
            elif kind in MAVLINK_KINDS:
                name = self.mavlink_json.frame(topic, payload, log_time_ns, received_ns)
                fields = self.mavlink_json.last_fields
                if name == "STATUSTEXT" and kind == "mavlink/down" and sysid is not None and fields:
                    lines.statustext(
                        log_time_ns, sysid, int(fields["severity"]), str(fields["text"])
                    )
            elif kind == "control":
                c = decode(payload, Control)
                self.foxglove.control(c.sysid, c.phi)
            elif kind == "status":
                lines.status(log_time_ns, decode(payload, Status))
            elif kind == "obstacles":
                obstacles = decode(payload, Obstacles)
                self.foxglove.obstacles([(o.c, o.r) for o in obstacles.spheres])
                lines.obstacles(log_time_ns, obstacles)
            elif kind == "ground/formation":
                f = decode(payload, FormationCommand)
                offsets = {int(i): d for i, d in f.offsets.items() if i.isdigit()}
                self.foxglove.formation(f.t_start, f.p0, f.v0, offsets)
                # (its line is the station's ground/event that says it took the command)
            elif kind == "ground/event":
                lines.ground_event(log_time_ns, decode(payload, GroundEvent))
            elif kind == "run/log":
                lines.run_log(log_time_ns, decode(payload, RunLog))
        except (msgspec.MsgspecError, IndexError, ValueError, OverflowError):
            pass

    def _fallback_time_ns(self, channel: _Channel, payload: bytes, received_ns: int) -> int:
        """No attachment: the payload's ``t``, else the last clock time, else wall clock."""
        if not channel.kind.startswith("mavlink/"):
            try:
                t = _time_decoder.decode(payload).t
            except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
                t = None
            if t is not None and -LIMIT <= t <= LIMIT:  # (NaN fails too)
                return round(t * 1e9)
            if t is not None:
                self.summary.bad_times += 1
        if self._last_clock_ns is not None:
            return self._last_clock_ns
        return received_ns - self.epoch_ns

    def _on_clock(self, tick: Clock, sim_ns: int | None) -> None:
        """A valid ``clock`` payload: the time of samples without one, and ``on_final_tick``;
        only from a tick that follows the last (a forged tick is recorded, not obeyed)."""
        if not self.clock_filter.accept(tick):
            return
        self._last_clock_ns = sim_ns if sim_ns is not None else round(tick.t * 1e9)
        if tick.final and self._on_final_tick is not None and not self.clock_filter.joined:
            self._on_final_tick()
