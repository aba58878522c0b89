"""``uavlink replay LOG``: republish a recorded run on Zenoh (and its MAVLink on UDP) with the original timing.

Every sample of the log goes out on its Zenoh key (topic = key, docs/reference/mcap.md),
payload bytes unchanged, with the sample's simulation time as its attachment (log time − the run's
``epoch_ns``), through blocking publishers (nothing is dropped), at the log-time deltas
divided by ``--rate`` (or as fast as possible with ``--max``). ``--mavlink udp:HOST:PORT``
also sends every vehicle's recorded ``mavlink/down`` frames to a ground station, so
QGroundControl or MAVProxy sees the swarm fly again. A damaged log replays what is intact
and the command says what was lost and exits 1. The user's guide is docs/replay.md.

The pieces that decide *what* and *when* (:func:`remap_topic`, :func:`topic_selected`,
:class:`Pacer`, :class:`ClockTicks`) are pure and take time as an argument; :func:`replay`
owns the session, the sockets, the terminal and the signals.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fnmatch
import ipaddress
import math
import os
import re
import select
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from uavlink.bus.keys import parse_key, swarm_prefix
from uavlink.bus.messages import Clock, encode
from uavlink.bus.session import (
    DEFAULT_ENDPOINT,
    ZenohOptions,
    add_zenoh_arguments,
    close_session,
    declare_publisher,
    open_session,
    options_from_args,
    sim_time_attachment,
)
from uavlink.errors import UserError
from uavlink.log.layout import is_derived_topic
from uavlink.log.reader import LogError, LogMessage, read_messages, read_run_metadata, scan_log
from uavlink.process.addresses import parse_udp
from uavlink.process.ports import free_tcp_port
from uavlink.process.signals import install_stop_signals

__all__ = [
    "ClockTicks",
    "LogOverview",
    "Pacer",
    "ReplayConfig",
    "ReplaySummary",
    "configure",
    "inspect_log",
    "remap_topic",
    "replay",
    "run",
    "topic_selected",
]

_PREFIX_RE = re.compile(r"^uavlink/[^/]+/")
_clock_decoder = msgspec.json.Decoder(Clock)
PAUSE_KEYS = frozenset(" pP")


# -- what to publish, where --------------------------------------------------------------
def remap_topic(topic: str, swarm: str | None) -> str:
    """The key a recorded topic is republished on: ``uavlink/<old>/…`` → ``uavlink/<swarm>/…``."""
    if swarm is None:
        return topic
    return _PREFIX_RE.sub(f"{swarm_prefix(swarm)}/", topic, count=1)


def topic_selected(topic: str, patterns: Sequence[str]) -> bool:
    """``--topics``: a glob against the topic without ``uavlink/<swarm>/``, or the whole topic.

    ``fnmatch`` rules: ``*`` also matches ``/``, so ``vehicle/*/state`` selects every
    vehicle's state and ``vehicle/2/*`` everything of vehicle 2. No patterns: everything.
    """
    if not patterns:
        return True
    short = _PREFIX_RE.sub("", topic, count=1)
    return any(fnmatch.fnmatchcase(short, p) or fnmatch.fnmatchcase(topic, p) for p in patterns)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class Pacer:
    """When each sample is due: log-time deltas divided by the rate, from an origin.

    The first sample after :meth:`restart` is due at once and sets the origin
    ``(log time, wall time)``; later ones at ``origin_wall + Δlog / rate``. A pause shifts
    the origin by its length; a rate change re-anchors at the last sample. ``rate=None``:
    everything is due at once (``--max``). Times in seconds, log times in ns.
    """

    def __init__(self, rate: float | None) -> None:
        self.rate = rate
        self._origin: tuple[int, float] | None = None
        self._last_ns: int | None = None
        self.paused_at: float | None = None

    def restart(self) -> None:
        self._origin = None

    def delay(self, log_ns: int, now: float) -> float:
        """Seconds until the sample at ``log_ns`` is due (≤ 0: now); marks it as the last."""
        self._last_ns = log_ns
        if self.rate is None:
            return 0.0
        if self._origin is None:
            self._origin = (log_ns, now)
            return 0.0
        origin_ns, origin_wall = self._origin
        return origin_wall + (log_ns - origin_ns) / 1e9 / self.rate - now

    def pause(self, now: float) -> None:
        if self.paused_at is None:
            self.paused_at = now

    def resume(self, now: float) -> None:
        if self.paused_at is not None and self._origin is not None:
            origin_ns, origin_wall = self._origin
            self._origin = (origin_ns, origin_wall + now - self.paused_at)
        self.paused_at = None

    def set_rate(self, rate: float, now: float) -> None:
        if self.rate is None:
            return
        self.rate = rate
        if self._origin is not None and self._last_ns is not None:
            self._origin = (self._last_ns, now if self.paused_at is None else self.paused_at)


class ClockTicks:
    """``--clock``: the ``clock`` ticks to publish, from the log.

    A log with a ``clock`` channel gives one tick per distinct recorded tick number (its
    ``tick`` and ``final``; ``t`` from the log time). Otherwise (a batch-engine log) a tick
    is derived from each new ``state`` log time: ``tick`` counts them from the log's start,
    ``t`` = its simulation time. :meth:`feed` sees every message in log-time order (also the
    skipped ones, so tick numbers stay those of the log) and returns the tick's payload
    before which the message must go out, or None.
    """

    def __init__(self, *, recorded: bool, epoch_ns: int) -> None:
        self.recorded = recorded
        self.epoch_ns = epoch_ns
        self.restart()

    def restart(self) -> None:
        self._seen: set[int] = set()
        self._last_ns: int | None = None
        self._next_tick = 0

    def feed(self, topic: str, log_ns: int, data: bytes) -> bytes | None:
        t = (log_ns - self.epoch_ns) / 1e9
        if self.recorded:
            if not topic.endswith("/clock"):
                return None
            try:
                recorded = _clock_decoder.decode(data)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return None
            if recorded.tick in self._seen:
                return None
            self._seen.add(recorded.tick)
            return encode(Clock(tick=recorded.tick, t=t, final=recorded.final))
        if not topic.endswith("/state") or (self._last_ns is not None and log_ns <= self._last_ns):
            return None
        self._last_ns = log_ns
        tick, self._next_tick = self._next_tick, self._next_tick + 1
        return encode(Clock(tick=tick, t=t))


# -- the log, before replaying it ---------------------------------------------------------
@dataclass
class LogOverview:
    """What replay needs to know before it starts: topics, span, epoch, damage found."""

    topics: dict[str, str]  # topic -> schema name
    start_ns: int
    end_ns: int
    epoch_ns: int
    swarm: str | None
    problems: list[str] = field(default_factory=list)
    data_lost: bool = False
    scanned: bool = False  # read completely (damaged or without a summary)


def inspect_log(path: Path) -> LogOverview:
    """The summary of a closed log (cheap), else a full :func:`scan_log` (damaged logs).

    Raises :class:`UserError` for a missing file, a folder, or a file that is not MCAP.
    """
    from uavlink.cli import existing_file

    existing_file(path)
    try:
        metadata = read_run_metadata(path)
        overview = _from_summary(path) or _from_scan(path)
    except LogError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    epoch = metadata.get("epoch_ns", "")
    overview.epoch_ns = int(epoch) if epoch.isdigit() else overview.start_ns
    overview.swarm = metadata.get("swarm") or next(
        (p.swarm for t in overview.topics if (p := parse_key(t)) is not None), None
    )
    return overview


def _from_summary(path: Path) -> LogOverview | None:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except Exception:  # any damage: the tolerant scan decides what is readable
        return None
    if summary is None or summary.statistics is None or not summary.statistics.message_count:
        return None
    schemas = {sid: s.name for sid, s in summary.schemas.items()}
    return LogOverview(
        topics={c.topic: schemas.get(c.schema_id, "") for c in summary.channels.values()},
        start_ns=summary.statistics.message_start_time,
        end_ns=summary.statistics.message_end_time,
        epoch_ns=0,
        swarm=None,
    )


def _from_scan(path: Path) -> LogOverview:
    scan = scan_log(path)
    if scan.start_ns is None or scan.end_ns is None:
        detail = f": {scan.problems[0]}" if scan.problems else ""
        raise UserError(f"{path}: no readable message in the log{detail}")
    return LogOverview(
        topics={t: c.schema_name for t, c in scan.channels.items() if scan.message_counts.get(t)},
        start_ns=scan.start_ns,
        end_ns=scan.end_ns,
        epoch_ns=0,
        swarm=None,
        problems=list(scan.problems),
        data_lost=bool(scan.lost) or scan.lost_after_ns is not None,
        scanned=True,
    )


# -- the replay ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ReplayConfig:
    log_path: Path
    zenoh: ZenohOptions | None  # None: --no-zenoh (MAVLink only)
    swarm: str | None = None  # remap uavlink/<old>/ to this swarm (None: keep)
    rate: float | None = 1.0  # None: --max
    start_s: float = 0.0  # from the log's first message
    end_s: float | None = None
    loop: bool = False
    topics: tuple[str, ...] = ()
    clock: bool = False
    mavlink: tuple[tuple[str, int], ...] = ()
    quiet: bool = False
    keyboard: bool = True  # pause/resume when stdin is a terminal
    # no endpoint was given: if no router answers on the default one, publish as a loopback
    # peer instead of failing (a replay to a MAVLink port works on its own)
    peer_fallback: bool = False


@dataclass
class ReplaySummary:
    published: int = 0
    mavlink_frames: int = 0
    clock_ticks: int = 0
    passes: int = 0
    topics: set[str] = field(default_factory=set)
    first_s: float | None = None  # simulation time of the first and last replayed sample
    last_s: float | None = None
    wall_s: float = 0.0
    stopped_by: str = "end of the log"
    problems: list[str] = field(default_factory=list)
    data_lost: bool = False
    prefix: str = ""

    def line(self) -> str:
        span = (
            f"t={self.first_s:.2f}–{self.last_s:.2f} s"
            if self.first_s is not None and self.last_s is not None
            else "nothing"
        )
        speed = ""
        if self.first_s is not None and self.last_s is not None and self.wall_s > 0:
            log_s = (self.last_s - self.first_s) * self.passes
            speed = f" (×{log_s / self.wall_s:.1f} real time)" if log_s > 0 else ""
        parts = [
            f"replayed {self.published} messages on {len(self.topics)} topics"
            f" ({span} of the log, {self.passes} pass{'es' if self.passes != 1 else ''})"
            f" in {self.wall_s:.2f} s{speed}" + (f" under {self.prefix}/" if self.prefix else "")
        ]
        if self.clock_ticks:
            parts.append(f"{self.clock_ticks} clock ticks")
        if self.mavlink_frames:
            parts.append(f"{self.mavlink_frames} MAVLink frames to UDP")
        parts.append(f"stopped: {self.stopped_by}")
        return "; ".join(parts)


class _Keyboard:
    """Single keys from a terminal in cbreak mode (restored on exit); inert otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.fd: int | None = None
        self._saved: Any = None
        if enabled and sys.stdin is not None and sys.stdin.isatty():
            self.fd = sys.stdin.fileno()

    def __enter__(self) -> _Keyboard:
        if self.fd is not None:
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None and self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def keys(self, timeout_s: float) -> str:
        """Keys typed within ``timeout_s`` (sleeps that long without a terminal)."""
        if self.fd is None:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return ""
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        return os.read(self.fd, 32).decode(errors="replace") if ready else ""


class _Progress:
    """One rich status line on stderr (a terminal only, not with --quiet)."""

    def __init__(self, enabled: bool, overview: LogOverview) -> None:
        self._live: Any = None
        self._end_s = (overview.end_ns - overview.epoch_ns) / 1e9
        self._next = 0.0
        if enabled:
            from rich.console import Console
            from rich.live import Live

            console = Console(stderr=True)
            if console.is_terminal:
                self._live = Live("", console=console, transient=True, auto_refresh=False)

    def __enter__(self) -> _Progress:
        if self._live is not None:
            self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.stop()

    def update(self, now: float, t_s: float, pacer: Pacer, summary: ReplaySummary) -> None:
        if self._live is None or (now < self._next and pacer.paused_at is None):
            return
        self._next = now + 0.2
        rate = "max" if pacer.rate is None else f"×{pacer.rate:g}"
        state = "  [bold yellow]paused[/] (space: resume)" if pacer.paused_at is not None else ""
        frames = f", {summary.mavlink_frames:,} MAVLink frames" if summary.mavlink_frames else ""
        self._live.update(
            f"[bold]replay[/] t = {t_s:8.2f} / {self._end_s:.2f} s  {rate}  "
            f"{summary.published:,} messages{frames}{state}",
            refresh=True,
        )


@dataclass
class _Route:
    publisher: Any  # None: not published on Zenoh
    mavlink: bool  # a mavlink/down frame for the UDP targets


def replay(
    config: ReplayConfig,
    *,
    stop: threading.Event | None = None,
    overview: LogOverview | None = None,
) -> ReplaySummary:
    """Replay ``config.log_path`` until its end (or ``--end``), SIGINT/SIGTERM or ``stop``."""
    overview = overview or inspect_log(config.log_path)
    start_ns = overview.start_ns + round(config.start_s * 1e9)
    end_ns = (
        overview.end_ns if config.end_s is None else overview.start_ns + round(config.end_s * 1e9)
    )
    stop = stop or threading.Event()
    summary = ReplaySummary(problems=list(overview.problems), data_lost=overview.data_lost)
    if config.swarm is not None:
        summary.prefix = swarm_prefix(config.swarm)
    session = open_replay_session(config)
    sockets = _udp_sockets(config.mavlink)
    restore_signals = install_stop_signals(stop, lambda name: setattr(summary, "stopped_by", name))
    try:
        with (
            _Keyboard(config.keyboard) as keyboard,
            _Progress(not config.quiet, overview) as progress,
        ):
            _run_passes(
                config, overview, session, sockets, start_ns, end_ns, stop, keyboard, progress,
                summary,
            )  # fmt: skip
    finally:
        restore_signals()
        for sock, _ in sockets:
            sock.close()
        if session is not None:
            close_session(session)  # the last samples leave before the process does
    return summary


def open_replay_session(config: ReplayConfig) -> Any:
    """The replay's Zenoh session (``None`` with ``--no-zenoh``).

    With no endpoint given and no router on :data:`DEFAULT_ENDPOINT`, a peer session that
    listens on a free loopback port, said in one line on stderr: a replay to ``--mavlink``
    needs no router, and a Zenoh subscriber can still connect to the printed endpoint.
    """
    if config.zenoh is None:
        return None
    try:
        return open_session(config.zenoh)
    except UserError:
        if not config.peer_fallback:
            raise
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    print(
        f"uavlink replay: no Zenoh router at {DEFAULT_ENDPOINT}; publishing as a Zenoh peer"
        f" listening on {listen} (start `uavlink router` or pass --zenoh-connect to reach a swarm)",
        file=sys.stderr,
    )
    peer = dataclasses.replace(config.zenoh, mode="peer", connect=(), listen=(listen,))
    return open_session(peer)


def _udp_sockets(targets: Sequence[tuple[str, int]]) -> list[tuple[socket.socket, tuple[str, int]]]:
    out = []
    for host, port in targets:
        try:
            info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
        except OSError as exc:
            raise UserError(f"--mavlink udp:{host}:{port}: {exc}") from None
        address = (str(info[0]), int(info[1]))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if _is_loopback(address[0]):
            sock.bind(("127.0.0.1", 0))  # loopback: never an address beyond this machine
        out.append((sock, address))
    return out


def _run_passes(
    config: ReplayConfig,
    overview: LogOverview,
    session: Any,
    sockets: list[tuple[socket.socket, tuple[str, int]]],
    start_ns: int,
    end_ns: int,
    stop: threading.Event,
    keyboard: _Keyboard,
    progress: _Progress,
    summary: ReplaySummary,
) -> None:
    pacer = Pacer(config.rate)
    epoch = overview.epoch_ns
    has_clock = any(t.endswith("/clock") for t in overview.topics)
    ticks = ClockTicks(recorded=has_clock, epoch_ns=epoch) if config.clock else None
    clock_pub = None
    if ticks is not None and session is not None:
        swarm = config.swarm or overview.swarm or "default"
        clock_pub = declare_publisher(session, f"{swarm_prefix(swarm)}/clock")
    routes: dict[str, _Route] = {}
    publishers: dict[str, Any] = {}
    monotonic = time.monotonic
    started = monotonic()
    seen_problems = set(summary.problems)
    handled = 0
    try:
        while not stop.is_set():
            pacer.restart()
            if ticks is not None:
                ticks.restart()
            problems: list[str] = []
            for msg in read_messages(config.log_path, problems=problems):
                log_ns = msg.log_time_ns
                tick = ticks.feed(msg.topic, log_ns, msg.data) if ticks is not None else None
                if log_ns < start_ns:
                    continue
                if log_ns > end_ns:
                    break
                route = routes.get(msg.topic)
                if route is None:
                    route = routes[msg.topic] = _route(msg, config, session, publishers, ticks)
                if route.publisher is None and not route.mavlink and tick is None:
                    continue
                now = monotonic()
                wait = pacer.delay(log_ns, now)
                handled += 1
                if wait > 0 or (handled & 511) == 0:
                    _wait(wait, pacer, keyboard, progress, stop, summary, log_ns, epoch)
                    if stop.is_set():
                        return
                attachment = sim_time_attachment((log_ns - epoch) / 1e9)
                if tick is not None:
                    if clock_pub is not None:
                        clock_pub.put(tick, attachment=attachment)
                    summary.clock_ticks += 1
                if route.publisher is not None:
                    route.publisher.put(msg.data, attachment=attachment)
                    summary.published += 1
                    summary.topics.add(msg.topic)
                if route.mavlink:
                    for sock, address in sockets:
                        with contextlib.suppress(OSError):  # nobody listening yet: UDP drops
                            sock.sendto(msg.data, address)
                    summary.mavlink_frames += 1
                t_s = (log_ns - epoch) / 1e9
                if summary.first_s is None:
                    summary.first_s = t_s
                summary.last_s = t_s
            summary.passes += 1
            for problem in problems:
                if problem not in seen_problems:
                    seen_problems.add(problem)
                    summary.problems.append(problem)
            if problems and not overview.scanned:
                # Damage the summary did not show (a bad chunk): let the full scan decide.
                scan = scan_log(config.log_path)
                summary.data_lost = bool(scan.lost) or scan.lost_after_ns is not None
                overview.scanned = True
            if not config.loop:
                break
    finally:
        summary.wall_s = monotonic() - started
        for publisher in publishers.values():
            publisher.undeclare()
        if clock_pub is not None:
            clock_pub.undeclare()


def _route(
    msg: LogMessage,
    config: ReplayConfig,
    session: Any,
    publishers: dict[str, Any],
    ticks: ClockTicks | None,
) -> _Route:
    parsed = parse_key(msg.topic)
    is_clock = parsed is not None and parsed.kind == "clock"
    mavlink = bool(config.mavlink) and parsed is not None and parsed.kind == "mavlink/down"
    publish = (
        session is not None
        and parsed is not None  # not one of ours: not a Zenoh sample
        and not (is_clock and ticks is not None)  # --clock publishes its own ticks
        and (
            topic_selected(msg.topic, config.topics)
            if not is_derived_topic(
                msg.topic
            )  # the writer derives these (Foxglove, decoded MAVLink)
            else bool(config.topics) and topic_selected(msg.topic, config.topics)
        )
    )
    publisher = None
    if publish:
        key = remap_topic(msg.topic, config.swarm)
        publisher = publishers.get(key) or declare_publisher(session, key)
        publishers[key] = publisher
    return _Route(publisher, mavlink)


def _wait(
    wait_s: float,
    pacer: Pacer,
    keyboard: _Keyboard,
    progress: _Progress,
    stop: threading.Event,
    summary: ReplaySummary,
    log_ns: int,
    epoch_ns: int,
) -> None:
    """Sleep until a sample is due, handling keys, pauses and the progress line."""
    monotonic = time.monotonic
    deadline = monotonic() + wait_s
    t_s = (log_ns - epoch_ns) / 1e9
    while not stop.is_set():
        now = monotonic()
        progress.update(now, t_s, pacer, summary)
        remaining = deadline - now if pacer.paused_at is None else 0.1
        if keyboard.fd is None and remaining > 0:
            stop.wait(min(remaining, 0.1))  # wakes at once on SIGINT/SIGTERM
            keys = ""
        else:
            keys = keyboard.keys(min(max(remaining, 0.0), 0.1))
        for key in keys:
            now = monotonic()
            if key in PAUSE_KEYS:
                if pacer.paused_at is None:
                    pacer.pause(now)
                else:
                    paused_for = now - pacer.paused_at
                    pacer.resume(now)
                    deadline += paused_for
            elif key in "+=" and pacer.rate is not None:
                pacer.set_rate(pacer.rate * 2, now)
                deadline = now + pacer.delay(log_ns, now)
            elif key == "-" and pacer.rate is not None:
                pacer.set_rate(pacer.rate / 2, now)
                deadline = now + pacer.delay(log_ns, now)
            elif key in "qQ":
                summary.stopped_by = "q pressed"
                stop.set()
        if pacer.paused_at is None and monotonic() >= deadline:
            return


# -- command line -------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="an MCAP log of uavlink (either engine)")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument(
        "--speed", type=float, default=1.0, metavar="X",
        help="X times the recorded speed (default 1)",
    )  # fmt: skip
    timing.add_argument(  # the old spelling of --speed
        "--rate", dest="speed", type=float, help=argparse.SUPPRESS
    )
    timing.add_argument("--max", action="store_true", help="as fast as possible")
    parser.add_argument(
        "--start", type=float, default=0.0, metavar="S",
        help="begin S seconds after the log's first message",
    )  # fmt: skip
    parser.add_argument(
        "--end", type=float, metavar="S", help="stop S seconds after the log's first message"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument(
        "--topics", action="append", default=[], metavar="GLOB",
        help="only topics matching GLOB, without or with uavlink/<swarm>/ (e.g. 'vehicle/*/state'); repeatable",
    )  # fmt: skip
    parser.add_argument(
        "--clock", action="store_true",
        help="publish `clock` ticks from the log time, so lockstep consumers follow the replay",
    )  # fmt: skip
    parser.add_argument(
        "--mavlink", action="append", default=[], metavar="udp:HOST:PORT",
        help="also send every vehicle's recorded mavlink/down frames to a ground station; repeatable",
    )  # fmt: skip
    parser.add_argument(
        "--no-zenoh", action="store_true",
        help="publish nothing on Zenoh (with --mavlink: a ground-station-only replay)",
    )  # fmt: skip
    parser.add_argument(
        "--quiet", action="store_true", help="no progress line, no summary (problems still shown)"
    )
    add_zenoh_arguments(parser)
    for action in parser._actions:  # the log's own swarm unless remapped
        if action.dest == "swarm":
            action.default = None
            action.help = "republish under uavlink/<NAME>/ instead of the log's own swarm"


def config_from_args(args: argparse.Namespace) -> tuple[ReplayConfig, LogOverview]:
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise UserError(f"{flag} must be a number of seconds ≥ 0, got {value:g}")
    if args.end is not None and args.end <= args.start:
        raise UserError(f"--end ({args.end:g} s) must come after --start ({args.start:g} s)")
    if not args.max and not (math.isfinite(args.speed) and args.speed > 0):
        raise UserError(f"--speed must be a positive number, got {args.speed:g}")
    targets = tuple(parse_udp(text, "--mavlink") for text in args.mavlink)
    if args.no_zenoh and not targets:
        raise UserError("--no-zenoh needs --mavlink udp:HOST:PORT: there would be nothing to do")
    path = Path(args.log)
    overview = inspect_log(path)
    span_s = (overview.end_ns - overview.start_ns) / 1e9
    if args.start > span_s:
        raise UserError(f"--start {args.start:g} s is after the log's end ({span_s:.2f} s)")
    if args.topics and not any(topic_selected(t, args.topics) for t in overview.topics):
        kinds = sorted({_PREFIX_RE.sub("", t) for t in overview.topics})
        raise UserError(
            f"--topics {' '.join(args.topics)} matches no topic of the log (it has {', '.join(kinds[:12])}{', …' if len(kinds) > 12 else ''})"
        )
    given_swarm = args.swarm
    args.swarm = given_swarm or overview.swarm or "default"
    options = options_from_args(args)
    config = ReplayConfig(
        log_path=path,
        zenoh=None if args.no_zenoh else options,
        swarm=given_swarm,
        rate=None if args.max else args.speed,
        start_s=args.start,
        end_s=args.end,
        loop=args.loop,
        topics=tuple(args.topics),
        clock=args.clock,
        mavlink=targets,
        quiet=args.quiet,
        peer_fallback=(
            not args.zenoh_connect
            and not args.zenoh_listen
            and not args.zenoh_config
            and args.zenoh_mode == "client"
        ),
    )
    return config, overview


def run(args: argparse.Namespace) -> int:
    config, overview = config_from_args(args)
    for problem in overview.problems:
        print(f"uavlink replay: {config.log_path}: {problem}", file=sys.stderr)
    if overview.problems:
        print("uavlink replay: replaying what is intact", file=sys.stderr)
    if config.mavlink and not any(t.endswith("/mavlink/down") for t in overview.topics):
        print(
            f"uavlink replay: {config.log_path} has no mavlink/down channel (a batch-engine log?):"
            " nothing goes to --mavlink",
            file=sys.stderr,
        )
    summary = replay(config, overview=overview)
    for problem in summary.problems[len(overview.problems) :]:
        print(f"uavlink replay: {config.log_path}: {problem}", file=sys.stderr)
    if not config.quiet:
        print(summary.line(), flush=True)
    if summary.data_lost:
        print(
            f"uavlink replay: {config.log_path} is damaged: data was lost (above); the intact part was replayed",
            file=sys.stderr,
        )
        return 1
    return 0
