"""``uavlink replay LOG``: republish a recorded run on Zenoh (and its MAVLink on UDP) with the original timing.

Every sample of the log goes out on its Zenoh key (topic = key, docs/reference/mcap.md),
payload bytes unchanged, with the sample's simulation time as its attachment (log time − the run's
``epoch_ns``), through blocking publishers (nothing is dropped), at the log-time deltas
divided by ``--rate`` (or as fast as possible with ``--max``). ``--mavlink udp:HOST:PORT``
also sends every vehicle's recorded ``mavlink/down`` frames to a ground station, so
QGroundControl or MAVProxy sees the swarm fly again. A damaged log replays what is intact
and the command says what was lost and exits 1 (the exit-status rule of every log tool,
docs/reference/cli.md). The user's guide is docs/replay.md.

The pieces that decide *what* goes *where* (:mod:`ground.replay_outputs`) and
*when* (:mod:`ground.replay_pacing`: :class:`Pacer`, :class:`ClockTicks`, pure,
time an argument) are apart; :func:`replay` owns the session, the sockets, the terminal
and the signals, and reads the log through :class:`~uavlink.log.walk.LogWalk`, whose
every pass also says what that pass lost.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground.replay_outputs import (
    DEFAULT_SWARM,
    Route,
    open_replay_session,
    route_topic,
    short_topic,
    topic_selected,
    udp_sockets,
)
from ground.replay_pacing import ClockTicks, Keyboard, Pacer, Progress, wait_until_due
from uavlink.bus.keys import parse_key, relative_topic, swarm_prefix
from uavlink.bus.session import (
    ZenohOptions,
    add_zenoh_arguments,
    close_session,
    declare_publisher,
    options_from_args,
    sim_time_attachment,
)
from uavlink.errors import UserError
from uavlink.log.layout import run_epoch_ns
from uavlink.log.live import FoxgloveLive, add_foxglove_argument, check_foxglove_port, serve_channel
from uavlink.log.reader import LogError, LogScan, read_run_metadata
from uavlink.log.walk import LogWalk
from uavlink.process.addresses import parse_udp
from uavlink.process.signals import install_stop_signals

__all__ = [
    "LogOverview",
    "ReplayConfig",
    "ReplaySummary",
    "config_from_args",
    "configure",
    "inspect_log",
    "replay",
    "run",
]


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
    """The summary of a closed log (cheap), else one :class:`LogWalk` read of it all
    (damaged logs, or a log without a summary).

    Raises :class:`UserError` for a missing file, a folder, or a file that is not MCAP.
    """
    from uavlink.cli import existing_file

    existing_file(path)
    try:
        overview = _from_summary(path)
        if overview is not None:
            metadata = read_run_metadata(path)
        else:
            walk = LogWalk(path)
            for _ in walk.messages():
                pass
            overview, metadata = _from_scan(path, walk.scan), walk.metadata
    except LogError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    epoch = run_epoch_ns(metadata)
    overview.epoch_ns = epoch if epoch is not None else overview.start_ns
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


def _from_scan(path: Path, scan: LogScan) -> LogOverview:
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
        data_lost=scan.data_lost,
        scanned=True,
    )


# -- the replay ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ReplayConfig:
    """What to replay and how (the command line's options, :func:`config_from_args`)."""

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
    foxglove: int | None = None  # also serve the log's JSON channels live on this port


@dataclass
class ReplaySummary:
    """What a replay did (:meth:`line`: the summary line it prints) and what it found lost."""

    published: int = 0
    served: int = 0  # messages served live to Foxglove (--foxglove)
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
        if self.served:
            parts.append(f"{self.served} messages served to Foxglove")
        parts.append(f"stopped: {self.stopped_by}")
        return "; ".join(parts)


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
    live = None
    if config.foxglove is not None:
        try:
            live = FoxgloveLive(config.foxglove)
        except OSError as exc:
            raise UserError(f"--foxglove {config.foxglove}: {exc}") from None
        if not config.quiet:
            print(f"replay: Foxglove WebSocket server on {live.url}", file=sys.stderr, flush=True)
    try:
        session = open_replay_session(config.zenoh, peer_fallback=config.peer_fallback)
    except BaseException:
        if live is not None:
            live.close()
        raise
    sockets = udp_sockets(config.mavlink)
    restore_signals = install_stop_signals(stop, lambda name: setattr(summary, "stopped_by", name))
    try:
        with (
            Keyboard(config.keyboard) as keyboard,
            Progress(not config.quiet, (overview.end_ns - overview.epoch_ns) / 1e9) as progress,
        ):
            _run_passes(
                config, overview, session, sockets, start_ns, end_ns, stop, keyboard, progress,
                summary, live,
            )  # fmt: skip
    finally:
        restore_signals()
        if live is not None:
            live.close()
        for sock, _ in sockets:
            sock.close()
        if session is not None:
            close_session(session)  # the last samples leave before the process does
    return summary


@dataclass(frozen=True, slots=True)
class _Listed:
    """A channel as the log's summary lists it, for :func:`serve_channel`."""

    topic: str
    schema: str
    message_encoding: str = "json"


def _run_passes(
    config: ReplayConfig,
    overview: LogOverview,
    session: Any,
    sockets: list[tuple[socket.socket, tuple[str, int]]],
    start_ns: int,
    end_ns: int,
    stop: threading.Event,
    keyboard: Keyboard,
    progress: Progress,
    summary: ReplaySummary,
    live: FoxgloveLive | None = None,
) -> None:
    pacer = Pacer(config.rate)
    epoch = overview.epoch_ns
    has_clock = any(relative_topic(t) == "clock" for t in overview.topics)
    ticks = ClockTicks(recorded=has_clock, epoch_ns=epoch) if config.clock else None
    clock_pub = None
    if ticks is not None and session is not None:
        swarm = config.swarm or overview.swarm or DEFAULT_SWARM
        clock_pub = declare_publisher(session, f"{swarm_prefix(swarm)}/clock")
    routes: dict[str, Route] = {}
    publishers: dict[str, Any] = {}
    served: dict[str, int | None] = {}  # topic → its live channel (None: not served)
    if live is not None:
        # Every JSON channel the summary names, advertised before the first message: a
        # client then meets one channel list, not channels added as it connects (a client
        # connecting while many were added at t = 0 once never got one of them).
        for topic, schema in overview.topics.items():
            if schema:
                served[topic] = serve_channel(live, len(served), _Listed(topic, schema))
    monotonic = time.monotonic
    started = monotonic()
    seen_problems = set(summary.problems)
    handled = 0
    try:
        while not stop.is_set():
            pacer.restart()
            if ticks is not None:
                ticks.restart()
            walk = LogWalk(config.log_path)  # the messages, and what this pass lost
            for msg in walk.messages():
                log_ns = msg.log_time_ns
                tick = ticks.feed(msg.topic, log_ns, msg.data) if ticks is not None else None
                if log_ns < start_ns:
                    continue
                if log_ns > end_ns:
                    break
                route = routes.get(msg.topic)
                if route is None:
                    route = routes[msg.topic] = route_topic(
                        msg.topic, session=session, publishers=publishers,
                        swarm=config.swarm or overview.swarm,
                        topics=config.topics, mavlink=bool(config.mavlink),
                        own_clock=ticks is not None,
                    )  # fmt: skip
                live_id = None
                if live is not None:
                    if msg.topic not in served:
                        served[msg.topic] = serve_channel(live, len(served), msg)
                    live_id = served[msg.topic]
                if (
                    route.publisher is None
                    and not route.mavlink
                    and tick is None
                    and live_id is None
                ):
                    continue
                now = monotonic()
                wait = pacer.delay(log_ns, now)
                handled += 1
                if wait > 0 or (handled & 511) == 0:
                    wait_until_due(wait, pacer, keyboard, progress, stop, summary, log_ns, epoch)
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
                if live is not None and live_id is not None:
                    live.message(live_id, log_ns, msg.data)
                    summary.served += 1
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
            problems = walk.scan.problems if walk.finished else []  # (not after --end)
            for problem in problems:
                if problem not in seen_problems:
                    seen_problems.add(problem)
                    summary.problems.append(problem)
            if problems and not overview.scanned:
                # Damage the summary did not show (a bad chunk): this pass read it all.
                summary.data_lost = walk.scan.data_lost
                overview.scanned = True
            if not config.loop:
                break
    finally:
        summary.wall_s = monotonic() - started
        for publisher in publishers.values():
            publisher.undeclare()
        if clock_pub is not None:
            clock_pub.undeclare()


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
    add_foxglove_argument(parser, "also serve the log's channels, paced as replayed,")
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
    foxglove = check_foxglove_port(args.foxglove)
    if args.no_zenoh and not targets and foxglove is None:
        raise UserError(
            "--no-zenoh needs --mavlink udp:HOST:PORT or --foxglove: there would be nothing to do"
        )
    path = Path(args.log)
    overview = inspect_log(path)
    span_s = (overview.end_ns - overview.start_ns) / 1e9
    if args.start > span_s:
        raise UserError(f"--start {args.start:g} s is after the log's end ({span_s:.2f} s)")
    if args.topics and not any(topic_selected(t, args.topics) for t in overview.topics):
        kinds = sorted({short_topic(t) for t in overview.topics})
        raise UserError(
            f"--topics {' '.join(args.topics)} matches no topic of the log (it has {', '.join(kinds[:12])}{', …' if len(kinds) > 12 else ''})"
        )
    given_swarm = args.swarm
    args.swarm = given_swarm or overview.swarm or DEFAULT_SWARM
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
        foxglove=foxglove,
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
    if config.mavlink and not any(
        (p := parse_key(t)) is not None and p.kind == "mavlink/down" for t in overview.topics
    ):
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
    if summary.problems or summary.data_lost:  # the rule of every log tool (docs/reference/cli.md)
        lost = "data was lost" if summary.data_lost else "no data was lost"
        print(
            f"uavlink replay: {config.log_path} is damaged ({lost}, above); the intact part was replayed",
            file=sys.stderr,
        )
        return 1
    return 0
