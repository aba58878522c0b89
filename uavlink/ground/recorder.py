"""``uavlink record``: write every sample of a live swarm to one MCAP log (docs/logs.md).

Subscribes to ``uavlink/<swarm>/**``. The Zenoh subscriber only enqueues (a Zenoh FIFO
channel, filled by Zenoh's own threads without the GIL); one writer thread drains it into
:class:`uavlink.log.writer.LogWriter`. Topic = key; ``log_time`` = epoch + the sample's
simulation time (its 8-byte attachment, else the payload's ``t``, else the last ``clock``
time, else the wall clock); ``publish_time`` = the wall-clock receive time.

Crash tolerance: the open chunk is ended and the file flushed at least once per
``--flush-interval`` (1 s), so a killed recorder loses at most about the last second; the
tolerant reader (:func:`uavlink.log.reader.read_messages`) reads such a file. SIGINT/SIGTERM (and,
with ``--stop-at-final``, a ``clock`` tick with ``final: true``) close the log cleanly.

Bad input (docs/logs.md "Bad input"): no sample can raise out of the writer thread. A
payload failing its kind's schema is kept raw on ``_invalid/<topic>``; the counts are in
the summary line and the ``uavlink.recording`` metadata. Flush markers
(``_flush/<zid>``, :func:`uavlink.bus.session.wait_recorded`) are acknowledged on the queryable
``_recorded/<zid>`` once everything before them is written, and are not recorded.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from datetime import datetime
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from uavlink.bus.keys import key, kind_type_name, parse_key, swarm_prefix
from uavlink.bus.lockstep import ClockFilter
from uavlink.bus.messages import (
    LIMIT,
    PAYLOAD_TYPES,
    Clock,
    Control,
    FormationCommand,
    Obstacles,
    decode,
    schema_bytes,
    schema_name,
)
from uavlink.bus.session import (
    ZenohOptions,
    add_zenoh_arguments,
    attachment_sim_time_ns,
    close_session,
    open_session,
    options_from_args,
)
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR
from uavlink.errors import UserError
from uavlink.log.foxglove_writer import FoxgloveWriter
from uavlink.log.layout import RUN_METADATA, is_derived_topic
from uavlink.log.mavlink_json import MavlinkJsonWriter
from uavlink.log.writer import LogWriter, run_metadata
from uavlink.process.signals import install_stop_signals
from uavlink.scenario import Scenario, load_scenario

__all__ = [
    "ANY_JSON_SCHEMA",
    "MAVLINK_DIALECT",
    "MAVLINK_ENCODING",
    "RAW_ENCODING",
    "RecordSummary",
    "Recorder",
    "RecorderConfig",
    "configure",
    "dialect_files",
    "record",
    "run",
]

# uavlink.mavlink speaks pymavlink.dialects.v20.common; its XML (and includes) is attached.
MAVLINK_DIALECT = "common"
MAVLINK_ENCODING = "mavlink2"  # one raw MAVLink 2 frame per message (docs/logs.md)
RAW_ENCODING = "raw"  # payloads of unknown kinds that are not JSON
ANY_JSON_SCHEMA = "uavlink.AnyJSON"  # payloads of unknown kinds that are JSON
RECORDING_METADATA = "uavlink.recording"
CLOCK_METADATA = "uavlink.clock"  # the clock's ClockStats, from its clock/stats sample
_ANY_JSON = b'{"$schema": "https://json-schema.org/draft/2020-12/schema", "description": "payload of a key kind uavlink does not know: any JSON value"}'
_TYPES = {t.__name__: t for t in PAYLOAD_TYPES}
_log = logging.getLogger("uavlink.recorder")


INVALID_PREFIX = "_invalid/"  # topic prefix of payloads that fail their kind's schema


class _TimeOnly(msgspec.Struct):
    t: float | None = None


_time_decoder = msgspec.json.Decoder(_TimeOnly)
# A simulation time the log can hold: |t| <= LIMIT s (int64 nanoseconds from the epoch).
_MAX_SIM_NS = round(LIMIT * 1e9)


# The kinds whose samples feed the derived channels (Recorder._derive).
_DERIVING_KINDS = frozenset(
    ("state", "control", "obstacles", "ground/formation", "mavlink/down", "mavlink/up")
)

# Flush markers: a session id (hex), and how many publishers' last markers are kept.
_ZID_RE = re.compile(r"^[0-9a-f]{1,64}$")
_MAX_MARKERS = 4096

# How long a stopping recorder keeps writing a backlog (samples queued before the stop).
_STOP_DRAIN_MAX_S = 120.0


def dialect_files(dialect: str = MAVLINK_DIALECT) -> list[tuple[str, bytes]]:
    """``(file name, XML)`` of a pymavlink v2.0 dialect and everything it includes."""
    folder = resources.files("pymavlink").joinpath("dialects", "v20")
    out: list[tuple[str, bytes]] = []
    todo = [f"{dialect}.xml"]
    while todo:
        name = todo.pop(0)
        if any(name == done for done, _ in out):
            continue
        data = folder.joinpath(name).read_bytes()
        out.append((name, data))
        todo += re.findall(r"<include>\s*([^<\s]+)\s*</include>", data.decode("utf-8"))
    return out


@dataclass(frozen=True)
class RecorderConfig:
    zenoh: ZenohOptions
    log_path: Path
    scenario: Scenario | None = None
    seed: int = 0
    engine: str = "swarm"
    stop_at_final: bool = False
    flush_interval_s: float = 1.0
    chunk_size: int = 1024 * 1024
    queue_capacity: int = 1 << 18
    quiet: bool = False


@dataclass
class RecordSummary:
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
    id: int
    kind: str
    sysid: int | None = None
    messages: int = 0
    payload_type: type[msgspec.Struct] | None = None


class Recorder:
    """The subscriber, the writer thread and the log of one recording.

    ``start()`` declares the subscriber and then the liveliness token
    ``uavlink/<swarm>/alive/recorder/0``; ``stop(reason)`` asks the writer to drain what
    has arrived and finish; ``close()`` waits for it and closes the log.
    """

    def __init__(self, config: RecorderConfig, session: Any) -> None:
        self.config = config
        self.session = session
        self.epoch_ns = time.time_ns()
        self.log = LogWriter(config.log_path, epoch_ns=self.epoch_ns, chunk_size=config.chunk_size)
        self.summary = RecordSummary(path=config.log_path)
        self._channels: dict[str, _Channel] = {}
        self._last_clock_ns: int | None = None
        self._clock_filter = ClockFilter(join_late=True)
        # Flush markers (uavlink.bus.wait_recorded): publisher zid -> the last nonce written.
        prefix = swarm_prefix(config.zenoh.swarm)
        self._marker_prefix = f"{prefix}/_flush/"
        self._recorded_prefix = f"{prefix}/_recorded/"
        self._flushed: OrderedDict[str, bytes] = OrderedDict()
        self._flushed_lock = threading.Lock()
        self._queryable: Any = None
        self._stop = threading.Event()
        self._stop_reason = ""
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._subscriber: Any = None
        self._token: Any = None
        # Derived channels (docs/foxglove.md): Foxglove frames and decoded MAVLink.
        self.foxglove = FoxgloveWriter(self.log, config.zenoh.swarm)
        self.mavlink_json = MavlinkJsonWriter(self.log)
        self.derived_skipped = 0
        self._write_header()

    def _write_header(self) -> None:
        scenario = self.config.scenario
        extra: dict[str, Any] = {
            "recorder": "uavlink record",
            "key_expr": f"{swarm_prefix(self.config.zenoh.swarm)}/**",
            "mavlink_dialect": MAVLINK_DIALECT,
            "mavlink_encoding": MAVLINK_ENCODING,
        }
        if scenario is not None:
            extra |= {
                "duration_s": scenario.duration_s,
                "control_period_s": scenario.control_period_s,
            }
        self.log.metadata(
            RUN_METADATA,
            run_metadata(
                scenario_name=scenario.name if scenario else "",
                scenario_text=scenario.text if scenario else "",
                seed=self.config.seed,
                engine=self.config.engine,
                swarm=self.config.zenoh.swarm,
                epoch_ns=self.epoch_ns,
                **extra,
            ),
        )
        for name, data in dialect_files():
            self.log.attachment(f"mavlink/{name}", "application/xml", data)
        self.log.flush()

    # -- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        import zenoh

        swarm = self.config.zenoh.swarm
        self._subscriber = self.session.declare_subscriber(
            f"{swarm_prefix(swarm)}/**", zenoh.handlers.FifoChannel(self.config.queue_capacity)
        )
        self._queryable = self.session.declare_queryable(
            f"{self._recorded_prefix}*", self._answer_recorded
        )
        self._thread.start()
        self._token = self.session.liveliness().declare_token(key(swarm, "alive/recorder/0"))

    def stop(self, reason: str) -> None:
        if not self._stop.is_set():
            self._stop_reason = reason
            self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._stop.wait(timeout)

    def close(self) -> RecordSummary:
        """Wait for the writer to drain, close the log, undeclare; the summary."""
        self.stop("closed")
        if self._thread.is_alive():
            self._thread.join()
        for entity in (self._token, self._queryable, self._subscriber):
            if entity is not None:
                entity.undeclare()
        self.summary.stopped_by = self._stop_reason
        for topic, channel in self._channels.items():
            self.summary.topics[topic] = channel.messages
        if self.summary.error is None:
            self.foxglove.finish()
            self.log.metadata(
                RECORDING_METADATA,
                {
                    "messages": str(self.summary.messages),
                    "topics": str(len(self.summary.topics)),
                    "stopped_by": self._stop_reason,
                    "end_wall_ns": str(time.time_ns()),
                    "writer_cpu_s": f"{self.summary.writer_cpu_s:.3f}",
                    "bad_clock_messages": str(self._clock_filter.bad),
                    **self.summary.bad_input(),
                },
            )
            if self.summary.clock:
                self.log.metadata(CLOCK_METADATA, self.summary.clock)
        self.log.close()
        self.summary.bytes = self.config.log_path.stat().st_size
        return self.summary

    # -- the writer thread ------------------------------------------------------------
    def _run(self) -> None:
        started = time.thread_time()
        try:
            self._drain()
        except Exception as exc:  # a full disk, a closed file: stop and say so
            self.summary.error = f"{type(exc).__name__}: {exc}"
            self.stop(f"error: {self.summary.error}")
        finally:
            self.summary.writer_cpu_s = time.thread_time() - started

    def _drain(self) -> None:
        recv = self._subscriber.try_recv
        interval = self.config.flush_interval_s
        monotonic = time.monotonic
        next_flush = monotonic() + interval
        unflushed = False
        quiet_since: float | None = None
        stop_deadline: float | None = None
        while True:
            sample = recv()
            if sample is not None:
                self._write(sample)
                unflushed = True
                quiet_since = None
                if self.summary.messages % 256 == 0:
                    now = monotonic()
                    if now >= next_flush:
                        self.log.flush()
                        unflushed, next_flush = False, now + interval
                    if stop_deadline is not None and now >= stop_deadline:
                        return  # samples keep coming after the stop: end anyway
                    if stop_deadline is None and self._stop.is_set():
                        stop_deadline = now + _STOP_DRAIN_MAX_S
                continue
            now = monotonic()
            if unflushed and now >= next_flush:
                self.log.flush()
                unflushed, next_flush = False, now + interval
            if self._stop.is_set():
                # Drain everything queued and in flight: stop after 0.2 s without samples
                # (a backlog is written out, never dropped; at most _STOP_DRAIN_MAX_S).
                stop_deadline = now + _STOP_DRAIN_MAX_S if stop_deadline is None else stop_deadline
                quiet_since = now if quiet_since is None else quiet_since
                if now - quiet_since >= 0.2 or now >= stop_deadline:
                    return
            time.sleep(0.002)

    def _channel(self, topic: str, payload: bytes) -> _Channel:
        parsed = parse_key(topic)
        kind = parsed.kind if parsed is not None else ""
        log = self.log
        if kind in ("mavlink/down", "mavlink/up"):
            metadata = {
                "dialect": MAVLINK_DIALECT,
                "dialect_attachment": f"mavlink/{MAVLINK_DIALECT}.xml",
                "direction": kind.removeprefix("mavlink/"),
                "sysid": str(parsed.sysid) if parsed is not None else "",
            }
            cid = log.register_channel(topic, MAVLINK_ENCODING, 0, metadata)
        else:
            type_name = kind_type_name(kind)
            payload_type = _TYPES.get(type_name) if type_name is not None else None
            if payload_type is not None:
                schema = log.schema(
                    schema_name(payload_type), "jsonschema", schema_bytes(payload_type)
                )
                cid = log.register_channel(topic, "json", schema)
            else:
                try:
                    msgspec.json.decode(payload)
                    schema = log.schema(ANY_JSON_SCHEMA, "jsonschema", _ANY_JSON)
                    cid = log.register_channel(topic, "json", schema)
                except (msgspec.DecodeError, RecursionError):
                    cid = log.register_channel(topic, RAW_ENCODING, 0)
        channel = _Channel(cid, kind, parsed.sysid if parsed is not None else None)
        if kind not in ("mavlink/down", "mavlink/up"):
            type_name = kind_type_name(kind)
            channel.payload_type = _TYPES.get(type_name) if type_name is not None else None
        self._channels[topic] = channel
        return channel

    def _write(self, sample: Any) -> None:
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
        topic = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        channel = self._channels.get(topic)
        if channel is None:
            if topic.startswith(self._marker_prefix):
                self._on_marker(topic.removeprefix(self._marker_prefix), payload)
                return
            if is_derived_topic(topic):  # written by this recorder from the samples below
                self.derived_skipped += 1
                return
            channel = self._channel(topic, payload)
            self.summary.topics[topic] = 0
        sim_ns = attachment_sim_time_ns(sample)
        if sim_ns is not None and not -_MAX_SIM_NS <= sim_ns <= _MAX_SIM_NS:
            self.summary.bad_times += 1
            sim_ns = None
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
            if kind == "clock":
                self._on_clock(msg, sim_ns)  # type: ignore[arg-type]
            elif kind == "clock/stats":
                self.summary.clock = {k: str(v) for k, v in msgspec.structs.asdict(msg).items()}
        if sim_ns is None:
            sim_ns = self._fallback_time_ns(channel, payload, received_ns)
        log_time_ns = self.epoch_ns + sim_ns
        self.log.write_message(channel.id, log_time_ns, received_ns, payload)
        self.summary.messages += 1
        channel.messages += 1
        if kind in _DERIVING_KINDS:
            self._derive(topic, kind, channel.sysid, payload, log_time_ns, received_ns)

    def _on_marker(self, zid: str, nonce: bytes) -> None:
        """A publisher's flush marker: everything it sent before is written now."""
        if not (_ZID_RE.match(zid) and len(nonce) <= 64):
            self.summary.invalid["_flush"] += 1
            return
        self.summary.markers += 1
        with self._flushed_lock:
            flushed = self._flushed
            flushed[zid] = nonce
            flushed.move_to_end(zid)
            while len(flushed) > _MAX_MARKERS:  # bounded whatever peers send
                flushed.popitem(last=False)

    def _answer_recorded(self, query: Any) -> None:
        zid = str(query.key_expr).removeprefix(self._recorded_prefix)
        with self._flushed_lock:
            nonce = self._flushed.get(zid)
        if nonce is not None:
            query.reply(query.key_expr, nonce)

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
        decoded JSON from raw MAVLink. A payload that does not decode derives nothing."""
        try:
            if kind == "state":
                if sysid is not None:
                    self.foxglove.state_payload(sysid, (log_time_ns - self.epoch_ns) / 1e9, payload)
            elif kind in ("mavlink/down", "mavlink/up"):
                self.mavlink_json.frame(topic, payload, log_time_ns, received_ns)
            elif kind == "control":
                c = decode(payload, Control)
                self.foxglove.control(c.sysid, c.phi)
            elif kind == "obstacles":
                obstacles = decode(payload, Obstacles)
                self.foxglove.obstacles([(o.c, o.r) for o in obstacles.spheres])
            elif kind == "ground/formation":
                f = decode(payload, FormationCommand)
                offsets = {int(i): d for i, d in f.offsets.items() if i.isdigit()}
                self.foxglove.formation(f.t_start, f.p0, f.v0, offsets)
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
        """A valid ``clock`` payload: the time of samples without one, and ``--stop-at-final``;
        only from a tick that follows the last (a forged tick is recorded, not obeyed)."""
        if not self._clock_filter.accept(tick):
            return
        self._last_clock_ns = sim_ns if sim_ns is not None else round(tick.t * 1e9)
        if tick.final and self.config.stop_at_final and not self._clock_filter.joined:
            self.stop("final clock tick")


def record(config: RecorderConfig, *, ready: threading.Event | None = None) -> RecordSummary:
    """Record until SIGINT/SIGTERM (or the final clock tick); the summary."""
    session = open_session(config.zenoh)
    try:
        recorder = Recorder(config, session)
        restore_signals = install_stop_signals(on_stop=recorder.stop)
        try:
            recorder.start()
            if ready is not None:
                ready.set()
            while not recorder.wait(0.5):
                pass
            return recorder.close()
        finally:
            restore_signals()
    finally:
        close_session(session)


def configure(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument(
        "--log", metavar="PATH", help="MCAP file to write (default logs/record-<swarm>-<time>.mcap)"
    )
    parser.add_argument(
        "--scenario",
        metavar=SCENARIO_METAVAR,
        help=f"the scenario being flown, {SCENARIO_HELP} (for the uavlink.run metadata)",
    )
    parser.add_argument("--seed", type=int, help="the run's seed (default: the scenario's, else 0)")
    parser.add_argument(
        "--engine", default="swarm", help="engine named in the metadata (default %(default)s)"
    )
    parser.add_argument(
        "--stop-at-final",
        action="store_true",
        help="close the log on a clock tick with final: true",
    )
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=1.0,
        metavar="S",
        help="end the open chunk and flush at least this often (default %(default)s s)",
    )
    parser.add_argument("--quiet", action="store_true", help="no summary line")


def config_from_args(args: argparse.Namespace) -> RecorderConfig:
    options = options_from_args(args)
    scenario = load_scenario(args.scenario) if args.scenario else None
    if not 0.01 <= args.flush_interval <= 60:
        raise UserError(f"--flush-interval must be within 0.01..60 s, got {args.flush_interval}")
    if args.log:
        path = Path(args.log)
    else:
        path = Path("logs") / f"record-{options.swarm}-{datetime.now():%Y%m%d-%H%M%S}.mcap"
    if path.exists() and path.is_dir():
        raise UserError(f"--log {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log {path}: cannot create its folder: {exc}") from None
    seed = args.seed if args.seed is not None else (scenario.seed if scenario else 0)
    return RecorderConfig(
        zenoh=options,
        log_path=path,
        scenario=scenario,
        seed=seed,
        engine=args.engine,
        stop_at_final=args.stop_at_final,
        flush_interval_s=args.flush_interval,
        quiet=args.quiet,
    )


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    try:
        summary = record(config)
    except OSError as exc:
        raise UserError(f"--log {config.log_path}: {exc}") from None
    if summary.error is not None:
        print(f"uavlink record: error: {summary.error}", file=sys.stderr)
        return 1
    if not config.quiet:
        print(summary.line(), flush=True)
    return 0
