"""``uavlink record``: write every sample of a live swarm to one MCAP log (DESIGN §8).

Subscribes to ``uavlink/<swarm>/**``. The Zenoh subscriber only enqueues (a Zenoh FIFO
channel, filled by Zenoh's own threads without the GIL); one writer thread drains it into
:class:`uavlink.log.LogWriter`. Topic = key; ``log_time`` = epoch + the sample's
simulation time (its 8-byte attachment, else the payload's ``t``, else the last ``clock``
time, else the wall clock); ``publish_time`` = the wall-clock receive time.

Crash tolerance: the open chunk is ended and the file flushed at least once per
``--flush-interval`` (1 s), so a killed recorder loses at most about the last second; the
tolerant reader (:func:`uavlink.log.read_messages`) reads such a file. SIGINT/SIGTERM (and,
with ``--stop-at-final``, a ``clock`` tick with ``final: true``) close the log cleanly.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from importlib import resources
from pathlib import Path
from types import FrameType
from typing import Any

import msgspec

from uavlink.bus import (
    ZenohOptions,
    add_zenoh_arguments,
    attachment_sim_time_ns,
    close_session,
    open_session,
    options_from_args,
)
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR
from uavlink.errors import UserError
from uavlink.foxglove import FoxgloveWriter, MavlinkJsonWriter, is_derived_topic
from uavlink.keys import key, kind_type_name, parse_key, swarm_prefix
from uavlink.log import RUN_METADATA, LogWriter, run_metadata
from uavlink.messages import (
    PAYLOAD_TYPES,
    Clock,
    Control,
    FormationCommand,
    Obstacles,
    schema_bytes,
    schema_name,
)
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
    "main",
    "record",
    "run",
]

# uavlink.mavlink speaks pymavlink.dialects.v20.common; its XML (and includes) is attached.
MAVLINK_DIALECT = "common"
MAVLINK_ENCODING = "mavlink2"  # one raw MAVLink 2 frame per message (docs/logs.md)
RAW_ENCODING = "raw"  # payloads of unknown kinds that are not JSON
ANY_JSON_SCHEMA = "uavlink.AnyJSON"  # payloads of unknown kinds that are JSON
RECORDING_METADATA = "uavlink.recording"
_ANY_JSON = b'{"$schema": "https://json-schema.org/draft/2020-12/schema", "description": "payload of a key kind uavlink does not know: any JSON value"}'
_TYPES = {t.__name__: t for t in PAYLOAD_TYPES}


class _TimeOnly(msgspec.Struct):
    t: float | None = None


_time_decoder = msgspec.json.Decoder(_TimeOnly)
_clock_decoder = msgspec.json.Decoder(Clock)
_control_decoder = msgspec.json.Decoder(Control)
_obstacles_decoder = msgspec.json.Decoder(Obstacles)
_formation_decoder = msgspec.json.Decoder(FormationCommand)


# The kinds whose samples feed the derived channels (Recorder._derive).
_DERIVING_KINDS = frozenset(
    ("state", "control", "obstacles", "ground/formation", "mavlink/down", "mavlink/up")
)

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

    def line(self) -> str:
        size = f"{self.bytes / 1e6:.1f} MB" if self.bytes >= 1e5 else f"{self.bytes} bytes"
        return f"recorded {self.messages} messages on {len(self.topics)} topics, {size}, to {self.path} ({self.stopped_by})"


@dataclass(slots=True)
class _Channel:
    id: int
    kind: str
    sysid: int | None = None
    messages: int = 0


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
        for entity in (self._token, self._subscriber):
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
                },
            )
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
                except msgspec.DecodeError:
                    cid = log.register_channel(topic, RAW_ENCODING, 0)
        channel = _Channel(cid, kind, parsed.sysid if parsed is not None else None)
        self._channels[topic] = channel
        return channel

    def _write(self, sample: Any) -> None:
        # The hot path: one call per recorded sample.
        received_ns = time.time_ns()
        topic = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        channel = self._channels.get(topic)
        if channel is None:
            if is_derived_topic(topic):  # written by this recorder from the samples below
                self.derived_skipped += 1
                return
            channel = self._channel(topic, payload)
            self.summary.topics[topic] = 0
        sim_ns = attachment_sim_time_ns(sample)
        kind = channel.kind
        if kind == "clock":
            self._on_clock(payload, sim_ns)
        if sim_ns is None:
            sim_ns = self._fallback_time_ns(channel, payload, received_ns)
        log_time_ns = self.epoch_ns + sim_ns
        self.log.write_message(channel.id, log_time_ns, received_ns, payload)
        self.summary.messages += 1
        channel.messages += 1
        if kind in _DERIVING_KINDS:
            self._derive(topic, kind, channel.sysid, payload, log_time_ns, received_ns)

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
                c = _control_decoder.decode(payload)
                self.foxglove.control(c.sysid, c.phi)
            elif kind == "obstacles":
                obstacles = _obstacles_decoder.decode(payload)
                self.foxglove.obstacles([(o.c, o.r) for o in obstacles.spheres])
            elif kind == "ground/formation":
                f = _formation_decoder.decode(payload)
                offsets = {int(i): d for i, d in f.offsets.items() if i.isdigit()}
                self.foxglove.formation(f.t_start, f.p0, f.v0, offsets)
        except (msgspec.DecodeError, msgspec.ValidationError, IndexError, ValueError):
            pass

    def _fallback_time_ns(self, channel: _Channel, payload: bytes, received_ns: int) -> int:
        """No attachment: the payload's ``t``, else the last clock time, else wall clock."""
        if not channel.kind.startswith("mavlink/"):
            try:
                t = _time_decoder.decode(payload).t
            except (msgspec.DecodeError, msgspec.ValidationError):
                t = None
            if t is not None:
                return round(t * 1e9)
        if self._last_clock_ns is not None:
            return self._last_clock_ns
        return received_ns - self.epoch_ns

    def _on_clock(self, payload: bytes, sim_ns: int | None) -> None:
        try:
            tick = _clock_decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        self._last_clock_ns = sim_ns if sim_ns is not None else round(tick.t * 1e9)
        if tick.final and self.config.stop_at_final:
            self.stop("final clock tick")


def record(config: RecorderConfig, *, ready: threading.Event | None = None) -> RecordSummary:
    """Record until SIGINT/SIGTERM (or the final clock tick); the summary."""
    session = open_session(config.zenoh)
    try:
        recorder = Recorder(config, session)
        previous: dict[int, Any] = {}

        def on_signal(signum: int, frame: FrameType | None) -> None:
            recorder.stop(signal.Signals(signum).name)

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, on_signal)
        try:
            recorder.start()
            if ready is not None:
                ready.set()
            while not recorder.wait(0.5):
                pass
            return recorder.close()
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)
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


def main(argv: Sequence[str] | None = None) -> int:
    from uavlink.cli import process_main

    return process_main(
        "python -m ground record", "record a live swarm to MCAP", configure, run, argv
    )


if __name__ == "__main__":
    sys.exit(main())
