"""``uavlink record``: write every sample of a live swarm to one MCAP log (docs/logs.md).

Subscribes to ``uavlink/<swarm>/**``. The Zenoh subscriber only enqueues (a Zenoh FIFO
channel, filled by Zenoh's own threads without the GIL); one writer thread drains it into
the log through :class:`ground.record_writer.SampleWriter` (which decides each
sample's channel and log time, and keeps bad input raw on ``_invalid/<topic>``).

Crash tolerance: the open chunk is ended and the file flushed at least once per
``--flush-interval`` (1 s) of wall time and of log time, so a killed recorder loses at most
about the last second of the flight (and, while it gets the CPU, of wall time); the
tolerant reader (:func:`uavlink.log.reader.read_messages`) reads such a file. SIGINT/SIGTERM (and,
with ``--stop-at-final``, a ``clock`` tick with ``final: true``) close the log cleanly.

Flush markers (``_flush/<zid>``, :func:`uavlink.bus.session.wait_recorded`) are acknowledged
on the queryable ``_recorded/<zid>`` once everything before them is written, and are not
recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import threading
import time
from collections import OrderedDict, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ground.record_writer import RecordSummary, SampleWriter
from uavlink.bus.denials import read_counts
from uavlink.bus.keys import key, swarm_prefix
from uavlink.bus.session import (
    ZenohOptions,
    add_zenoh_arguments,
    options_from_args,
    process_session,
)
from uavlink.cli import (
    SCENARIO_HELP,
    SCENARIO_METAVAR,
    add_force_argument,
    add_log_rate_argument,
    default_log_path,
    log_every_of,
    writable_log_path,
)
from uavlink.errors import UserError
from uavlink.log.layout import CLOCK_METADATA, RUN_METADATA
from uavlink.log.live import FoxgloveLive, add_foxglove_argument, check_foxglove_port
from uavlink.log.mavlink_json import MAVLINK_DIALECT, MAVLINK_ENCODING, attach_dialect
from uavlink.log.run_data import log_rate_metadata
from uavlink.log.writer import LogWriter, run_metadata
from uavlink.scenario import Scenario, load_scenario

__all__ = ["Recorder", "RecorderConfig", "config_from_args", "configure", "record", "run"]

RECORDING_METADATA = "uavlink.recording"
# (CLOCK_METADATA: the clock's ClockStats, from its clock/stats sample)

# Flush markers: a session id (hex), and how many publishers' last markers are kept.
_ZID_RE = re.compile(r"^[0-9a-f]{1,64}$")
_MAX_MARKERS = 4096
_MARKERS_PER_ZID = 8  # (answered as the nonces, space-separated)

# How long a stopping recorder keeps writing a backlog (samples queued before the stop).
_STOP_DRAIN_MAX_S = 120.0


@dataclass(frozen=True)
class RecorderConfig:
    """What one recording is made with (from ``uavlink record``'s command line, or a test)."""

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
    log_every: int = 1  # --log-rate: the per-tick channels of every log_every-th tick
    foxglove_port: int | None = None  # serve the log's JSON channels live (uavlink.log.live)
    # --denials: a guest gateway's counts file, read at close (docs/security.md)
    denials_path: Path | None = None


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
        self.live: FoxgloveLive | None = None
        if config.foxglove_port is not None:
            try:
                self.live = FoxgloveLive(config.foxglove_port)
            except OSError as exc:
                raise UserError(f"--foxglove {config.foxglove_port}: {exc}") from None
            print(
                f"record: Foxglove WebSocket server on {self.live.url}", file=sys.stderr, flush=True
            )
        self.log = LogWriter(config.log_path, epoch_ns=self.epoch_ns, chunk_size=config.chunk_size)
        if self.live is not None:
            self.log.add_sink(self.live)
        self.summary = RecordSummary(path=config.log_path)
        # Flush markers (uavlink.bus.wait_recorded): publisher zid -> the last nonce written.
        self._recorded_prefix = f"{swarm_prefix(config.zenoh.swarm)}/_recorded/"
        self._flushed: OrderedDict[str, deque[bytes]] = OrderedDict()
        self._flushed_lock = threading.Lock()
        self._queryable: Any = None
        self._stop = threading.Event()
        self._stop_reason = ""
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._subscriber: Any = None
        self._token: Any = None
        self.samples = SampleWriter(
            self.log, self.epoch_ns, config.zenoh.swarm, self.summary,
            on_marker=self._on_marker,
            on_final_tick=(lambda: self.stop("final clock tick")) if config.stop_at_final else None,
            log_every=config.log_every,
        )  # fmt: skip
        self._write = self.samples.write  # one sample (the hot path: no call in between)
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
                **log_rate_metadata(scenario.period_ms, self.config.log_every),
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
        attach_dialect(self.log)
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
        self.summary.topics.update(self.samples.topic_counts())
        if self.summary.error is None:
            self.samples.foxglove.finish()
            self.log.metadata(
                RECORDING_METADATA,
                {
                    "messages": str(self.summary.messages),
                    "topics": str(len(self.summary.topics)),
                    "stopped_by": self._stop_reason,
                    "end_wall_ns": str(time.time_ns()),
                    "writer_cpu_s": f"{self.summary.writer_cpu_s:.3f}",
                    "bad_clock_messages": str(self.samples.clock_filter.bad),
                    **self.summary.bad_input(),
                },
            )
            if self.config.denials_path is not None and self.summary.clock:
                # the gateway's final counts (it stops before the recorder), not those the
                # clock's statistics had at the final tick
                final = read_counts(self.config.denials_path)
                self.summary.clock["denied"] = json.dumps(final)
            if self.summary.clock:
                self.log.metadata(CLOCK_METADATA, self.summary.clock)
        self.log.close()
        if self.live is not None:
            self.live.close()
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
        # A flush is due once --flush-interval has passed on the wall clock, or once the
        # samples written since the last one span that much log time: the second bounds
        # what a kill loses in flight time however little CPU the recorder was given
        # (tested every 256 samples, so a peer's wild times cost at most one flush per 256).
        recv = self._subscriber.try_recv
        writer = self.samples
        interval = self.config.flush_interval_s
        interval_ns = round(interval * 1e9)
        monotonic = time.monotonic
        next_flush = monotonic() + interval
        unflushed = False
        quiet_since: float | None = None
        stop_deadline: float | None = None

        def flush(now: float) -> float:
            self.log.flush()
            writer.flushed()
            return now + interval

        samples = 0
        while True:
            sample = recv()
            if sample is not None:
                self._write(sample)
                unflushed = True
                quiet_since = None
                samples += 1  # (not messages: a process's records sample is several)
                if samples % 256 == 0:
                    now = monotonic()
                    if now >= next_flush or writer.unflushed_span_ns() >= interval_ns:
                        next_flush, unflushed = flush(now), False
                    if stop_deadline is not None and now >= stop_deadline:
                        return  # samples keep coming after the stop: end anyway
                    if stop_deadline is None and self._stop.is_set():
                        stop_deadline = now + _STOP_DRAIN_MAX_S
                continue
            now = monotonic()
            if unflushed and now >= next_flush:
                next_flush, unflushed = flush(now), False
            if self._stop.is_set():
                # Drain everything queued and in flight: stop after 0.2 s without samples
                # (a backlog is written out, never dropped; at most _STOP_DRAIN_MAX_S).
                stop_deadline = now + _STOP_DRAIN_MAX_S if stop_deadline is None else stop_deadline
                quiet_since = now if quiet_since is None else quiet_since
                if now - quiet_since >= 0.2 or now >= stop_deadline:
                    return
            time.sleep(0.002)

    def _on_marker(self, zid: str, nonce: bytes) -> None:
        """A publisher's flush marker: everything it sent before is written now. The last
        few markers of each zid are kept: one put on another process's key (a forgery by a
        role that may put markers at all, docs/security.md) cannot make it wait."""
        if not (_ZID_RE.match(zid) and len(nonce) <= 64):
            self.summary.invalid["_flush"] += 1
            return
        self.summary.markers += 1
        with self._flushed_lock:
            flushed = self._flushed
            kept = flushed.pop(zid, None) or deque(maxlen=_MARKERS_PER_ZID)
            kept.append(nonce)
            flushed[zid] = kept
            while len(flushed) > _MAX_MARKERS:  # bounded whatever peers send
                flushed.popitem(last=False)

    def _answer_recorded(self, query: Any) -> None:
        zid = str(query.key_expr).removeprefix(self._recorded_prefix)
        with self._flushed_lock:
            kept = self._flushed.get(zid)
            nonces = None if kept is None else b" ".join(kept)
        if nonces is not None:
            query.reply(query.key_expr, nonces)


def record(config: RecorderConfig, *, ready: threading.Event | None = None) -> RecordSummary:
    """Record until SIGINT/SIGTERM (or the final clock tick); the summary."""
    with process_session(config.zenoh) as (session, stop):
        recorder = Recorder(config, session)
        stop.then(recorder.stop)
        recorder.start()
        if ready is not None:
            ready.set()
        while not recorder.wait(0.5):
            pass
        return recorder.close()


def configure(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    parser.add_argument(
        "--log", metavar="PATH", help="MCAP file to write (default logs/record-<swarm>-<time>.mcap)"
    )
    add_force_argument(parser)
    parser.add_argument(
        "--scenario",
        metavar=SCENARIO_METAVAR,
        help=f"the scenario being flown, {SCENARIO_HELP} (for the uavlink.run metadata)",
    )
    parser.add_argument("--seed", type=int, help="the run's seed (default: the scenario's, else 0)")
    parser.add_argument(
        "--duration", type=float, metavar="S",
        help="with --scenario: the duration flown, if not the scenario's (uavlink run --duration)",
    )  # fmt: skip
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
        help="end the open chunk and flush at least this often, in wall time and in log time"
        " (default %(default)s s)",
    )
    add_log_rate_argument(parser, "with --scenario: ")
    add_foxglove_argument(parser, "also serve the log's channels live")
    parser.add_argument(
        "--denials", metavar="FILE", type=Path,
        help="a guest gateway's counts file (uavlink router --count-denials): its counts at"
        " the recorder's close go to the log's uavlink.clock metadata (uavlink run passes it)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no summary line")


def config_from_args(args: argparse.Namespace) -> RecorderConfig:
    options = options_from_args(args)
    scenario = load_scenario(args.scenario) if args.scenario else None
    if args.duration is not None:
        if scenario is None or not (math.isfinite(args.duration) and args.duration > 0):
            raise UserError("--duration needs --scenario and a positive number of seconds")
        scenario = scenario.replace(duration_s=args.duration)
    if not 0.01 <= args.flush_interval <= 60:
        raise UserError(f"--flush-interval must be within 0.01..60 s, got {args.flush_interval}")
    log_rate = getattr(args, "log_rate", None)
    if log_rate is not None and scenario is None:
        raise UserError("--log-rate needs --scenario (its control rate)")
    log_every = log_every_of(log_rate, scenario.period_ms) if scenario is not None else 1
    path = writable_log_path(args.log or default_log_path(f"record-{options.swarm}"), args.force)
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
        log_every=log_every,
        foxglove_port=check_foxglove_port(args.foxglove),
        denials_path=args.denials,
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
