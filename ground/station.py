"""``uavlink ground``: the ground station (reconfiguration authority, obstacles, monitor).

``uavlink ground --scenario X --swarm S`` runs the station. It publishes the scenario's
reconfiguration schedule on ``ground/formation`` (one ``FormationCommand`` per schedule
item, id = index + 1, as the batch engine logs them: :mod:`ground.options`)
``--lead`` seconds of simulation time ahead of each ``t_start``, publishes ``obstacles``,
answers both keys as Zenoh queryables for late joiners, adopts commands other processes
publish, turns agents' ``status`` into ``ack`` events and vanished liveliness tokens into
``lost`` events, and shows a live monitor. It is a lockstep participant (role ``ground``,
id 0). With ``--gcs``/``--gcs-listen`` it runs the GCS bridge too
(:mod:`ground.gcs_bridge`; ``--bridge-only``: nothing else).

The same command's ``formation NAME`` action sends one command to a running swarm
(:mod:`ground.formation_command`). The protocol is written down in docs/ground.md.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from ground.formation_command import add_formation_parser, run_formation
from ground.gcs_bridge import GcsBridge, announce_bridge, bridge_addresses, run_bridge_only
from ground.monitor import SwarmView, valid_command
from ground.options import add_ground_arguments, check_seconds
from uavlink.bus import records
from uavlink.bus.channels import kinds, payload_type
from uavlink.bus.keys import key, parse_key
from uavlink.bus.lockstep import Participant
from uavlink.bus.messages import (
    Clock,
    FormationCommand,
    GroundEvent,
    State,
    Status,
    decode,
    encode,
)
from uavlink.bus.session import (
    ZenohOptions,
    options_from_args,
    process_session,
    sim_time_attachment,
)
from uavlink.cli import add_clock_argument
from uavlink.control.checks import check_state
from uavlink.errors import UserError
from uavlink.operator.commands import (
    DEFAULT_LEAD_S,
    command_detail,
    obstacles_payload,
    scheduled_commands,
)
from uavlink.process.signing import add_signing_key_argument, signing_key_from_args
from uavlink.scenario import Scenario, load_scenario

__all__ = ["GroundStation", "StationConfig", "configure", "run", "run_station"]

_log = logging.getLogger("ground")

ROLE, IDENT = "ground", 0
_POLL_S = 0.05
_MONITOR_HZ = 4


# -- the station ----------------------------------------------------------------------------


@dataclass(frozen=True)
class StationConfig:
    """What the station runs with (from ``uavlink ground``'s command line, or a test)."""

    scenario: Scenario
    zenoh: ZenohOptions
    lead_s: float = DEFAULT_LEAD_S
    lockstep: bool = True
    monitor: bool = False  # rich Live on stderr; otherwise one line per event
    gcs: tuple[str, ...] = ()  # --gcs udp:HOST:PORT: ground stations the bridge sends to
    gcs_listen: str | None = None  # --gcs-listen udp:HOST:PORT (default udp:127.0.0.1:0)
    # --signing-key: the bridge takes only GCS frames signed with it (never shown)
    signing_key: bytes | None = field(default=None, repr=False)
    # --watch: only watch a running swarm (its own station commands it): publish nothing,
    # answer no query, take no part in lockstep; the commands held come from that station
    watch: bool = False


class GroundStation:
    """The station's Zenoh side around a :class:`~ground.monitor.SwarmView`.

    Zenoh callbacks only update the view under ``lock`` and queue what must be published;
    the main loop (:meth:`serve`) publishes, so no callback ever blocks on the network.
    """

    def __init__(
        self,
        session: Any,
        config: StationConfig,
        on_event: Callable[[GroundEvent], None] | None = None,
    ) -> None:
        import zenoh

        self.session = session
        self.config = config
        self.swarm = swarm = config.zenoh.swarm
        self.on_event = on_event
        self.lock = threading.Lock()
        self.view = SwarmView(
            config.scenario.vehicle_ids, title=f"uavlink ground · {swarm} · {config.scenario.name}"
        )
        self.pending: deque[FormationCommand] = deque(
            []
            if config.watch
            else sorted(scheduled_commands(config.scenario), key=lambda c: (c.t_start, c.id))
        )
        self.reserved_ids = {c.id for c in self.pending}
        self.view.pending_commands = len(self.pending)
        self.obstacles = obstacles_payload(config.scenario)
        self._outbox: deque[tuple[str, msgspec.Struct]] = deque()
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self._pubs = (
            {}
            if config.watch
            else {
                kind: session.declare_publisher(key(swarm, kind), **reliable)
                for kind in kinds(publisher="ground")
            }
        )
        self._entities: list[Any] = list(self._pubs.values())
        self._entities += [
            session.declare_subscriber(key(swarm, "ground/formation"), self._on_formation),
            session.declare_subscriber(key(swarm, "vehicle/*/status"), self._on_vehicle),
        ]
        if config.monitor:  # the per-tick channels only for the live view that shows them
            self._entities += [
                session.declare_subscriber(key(swarm, "vehicle/*/state"), self._on_vehicle),
                # the agents' links, in their processes' records (uavlink.bus.records)
                session.declare_subscriber(key(swarm, "records/agent/*"), self._on_records),
            ]
        if not config.watch:
            self._entities += [
                session.declare_queryable(key(swarm, "ground/formation"), self._answer_formations),
                session.declare_queryable(key(swarm, "obstacles"), self._answer_obstacles),
            ]
        self._entities.append(
            session.liveliness().declare_subscriber(
                key(swarm, "alive/**"), self._on_alive, history=True
            )
        )
        # Ticks at the scenario's period, from 0 (in lockstep the clock waits for this
        # station; without it, the station may join a run already going).
        self.participant = Participant(
            session, swarm, ROLE, IDENT,
            period_s=config.scenario.period_ms / 1000.0, join_late=not config.lockstep,
        )  # fmt: skip

    # -- Zenoh callbacks (peer input: bad payloads are counted, never raised) -----------

    def _decode(self, sample: Any, payload_type: type[Any], kind: str) -> Any:
        try:
            return decode(sample.payload.to_bytes(), payload_type)
        except msgspec.MsgspecError:
            with self.lock:
                self._count_bad(kind)
            return None

    def _count_bad(self, kind: str) -> None:
        self.view.bad(kind)
        if self.view.bad_payloads[kind] == 1:
            _log.warning("ignoring a bad payload on %s (further ones are only counted)", kind)

    def _on_vehicle(self, sample: Any) -> None:
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.sysid is None:
            return
        self._take(parsed.kind, parsed.sysid, sample.payload.to_bytes())

    def _on_records(self, sample: Any) -> None:
        unpacked = records.unpack(sample.payload.to_bytes(), "agent")
        if unpacked is None:
            with self.lock:
                self._count_bad("link")
            return
        for sysid, kind, _t_ns, payload in unpacked:
            if kind == records.LINK:
                self._take("link", sysid, payload)

    def _take(self, kind: str, sysid: int, payload: bytes) -> None:
        """A vehicle's ``state``, ``status`` or ``link``: checked, then into the view."""
        msg: Any
        try:
            msg = decode(payload, payload_type(kind))
        except msgspec.MsgspecError:
            msg = None
        with self.lock:
            if msg is None:
                self._count_bad(kind)
                return
            if (
                msg.sysid != sysid
                or (isinstance(msg, State) and check_state(msg, self.config.scenario) is not None)
                or not self.view.in_sequence(kind, msg.sysid, msg.seq)
            ):
                self._count_bad(kind)
            elif isinstance(msg, State):
                self.view.on_state(msg)
            elif isinstance(msg, Status):
                self._queue_events(self.view.on_status(msg))
            else:
                self.view.on_link(msg)

    def _on_formation(self, sample: Any) -> None:
        command = self._decode(sample, FormationCommand, "ground/formation")
        if command is None:
            return
        with self.lock:
            if not valid_command(command, self.config.scenario):
                self._count_bad("ground/formation")
                return
            self._adopt(command)

    def _adopt(self, command: FormationCommand) -> None:
        """A command published by someone else: hold it unless its id is taken (conflict)."""
        reserved = command.id in self.reserved_ids and command.id not in self.view.commands
        outcome = "conflict" if reserved else self.view.add_command(command)
        if outcome == "same":
            return  # our own publication coming back, or a repeat
        if outcome == "conflict":
            used_by = (
                "a scheduled command"
                if reserved
                else f"formation {self.view.commands[command.id].name}"
            )
            ev = self.view.event(
                "conflict", None, f"{command_detail(command)}: id already used by {used_by}"
            )
        else:
            late = " (late: t_start is in the past)" if command.t_start < self.view.t else ""
            ev = self.view.event(
                "command", None, f"{command_detail(command)} t_start {command.t_start:g}{late}"
            )
        self._queue_events([ev])

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        prefix = key(self.swarm, "alive/")
        role, _, ident = str(sample.key_expr).removeprefix(prefix).partition("/")
        if not ident.isdigit():
            return
        with self.lock:
            self._queue_events(
                self.view.on_alive(role, int(ident), sample.kind == zenoh.SampleKind.PUT)
            )

    def _answer_formations(self, query: Any) -> None:
        with self.lock:
            commands = [self.view.commands[i] for i in sorted(self.view.commands)]
            t = self.view.t
        for command in commands:
            query.reply(query.key_expr, encode(command), attachment=sim_time_attachment(t))

    def _answer_obstacles(self, query: Any) -> None:
        with self.lock:
            t = self.view.t
        query.reply(query.key_expr, encode(self.obstacles), attachment=sim_time_attachment(t))

    # -- publishing (main thread) -----------------------------------------------------------

    def _queue_events(self, events: list[GroundEvent]) -> None:
        self._outbox.extend(("ground/event", ev) for ev in events)

    def flush(self) -> None:
        """Publish what the callbacks queued, in order, stamped with the current sim time."""
        while True:
            with self.lock:
                if not self._outbox:
                    return
                kind, payload = self._outbox.popleft()
                t = self.view.t
            publisher = self._pubs.get(kind)  # (none when watching: the events only shown)
            if publisher is not None:
                publisher.put(encode(payload), attachment=sim_time_attachment(t))
            if kind == "ground/event" and self.on_event is not None:
                self.on_event(payload)  # type: ignore[arg-type]

    def issue_due(self, t: float) -> list[FormationCommand]:
        """Publish every scheduled command with ``t_start <= t + lead`` not yet published."""
        issued = []
        with self.lock:
            while self.pending and self.pending[0].t_start <= t + self.config.lead_s + 1e-9:
                command = self.pending.popleft()
                self.view.add_command(command)
                self._outbox.append(("ground/formation", command))
                self._queue_events(
                    [
                        self.view.event(
                            "command",
                            None,
                            f"{command_detail(command)} t_start {command.t_start:g}",
                        )
                    ]
                )
                issued.append(command)
            self.view.pending_commands = len(self.pending)
        self.flush()
        return issued

    def publish_obstacles(self) -> None:
        with self.lock:
            self._outbox.append(("obstacles", self.obstacles))
        self.flush()

    def serve(self, stop: threading.Event) -> None:
        """Command 1 and the obstacles, then follow the clock until the final tick or ``stop``
        (watching: the commands the swarm's station holds, then follow the clock)."""
        if self.config.watch:
            self._query_commands()
        else:
            self.issue_due(0.0)
            self.publish_obstacles()
        if self.config.lockstep and not self.config.watch:
            self.participant.ready()
        while not stop.is_set():
            tick = self.participant.next_tick(timeout_s=_POLL_S)
            if tick is None:
                self.flush()
                continue
            self._on_tick(tick)
            if tick.final:
                break
        self.report_bad_input()

    def _query_commands(self) -> None:
        """The commands the swarm's own station holds (its ``ground/formation`` queryable),
        held as any command heard: a watcher that joins late shows the active formation."""
        import zenoh

        replies = self.session.get(
            key(self.swarm, "ground/formation"), timeout=5.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        )  # fmt: skip
        for reply in replies:
            if reply.ok is not None:
                self._on_formation(reply.ok)
        self.flush()

    def bad_input(self) -> dict[str, int]:
        """Peer input refused so far, by key kind (``clock``: the participant's count)."""
        with self.lock:
            self._note_bad_clock()
            return {kind: n for kind, n in sorted(self.view.bad_payloads.items()) if n}

    def _note_bad_clock(self) -> None:
        if self.participant.bad_clock_messages:
            self.view.bad_payloads["clock"] = self.participant.bad_clock_messages

    def report_bad_input(self) -> None:
        """A ``bad_input`` ground/event with the counts, if anything was refused."""
        if not self.bad_input():
            return
        with self.lock:
            detail = "ignored " + self.view.bad_input_detail()
            self._queue_events([self.view.event("bad_input", None, detail)])
        self.flush()

    def _on_tick(self, tick: Clock) -> None:
        with self.lock:
            self.view.t, self.view.tick, self.view.final = tick.t, tick.tick, tick.final
            self._note_bad_clock()
        self.issue_due(tick.t)
        if self.config.lockstep and not self.config.watch:
            self.participant.done(tick.tick)

    def close(self) -> None:
        self.participant.close()
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already
                _log.debug("undeclare failed", exc_info=True)


def _print_event(ev: GroundEvent) -> None:
    who = "" if ev.sysid is None else f" UAV {ev.sysid}"
    print(f"ground: t={ev.t:.2f} s {ev.kind}{who}: {ev.detail}", file=sys.stderr, flush=True)


def run_station(config: StationConfig, stop: threading.Event | None = None) -> int:
    """Run the station until the clock's final tick or ``stop`` (SIGINT/SIGTERM set it)."""
    gcs_bridge = (config.gcs or config.gcs_listen) and bridge_addresses(
        config.gcs, config.gcs_listen
    )
    with process_session(config.zenoh, stop) as (session, request):
        station: GroundStation | None = None
        bridge: GcsBridge | None = None
        live = None
        try:
            station = GroundStation(
                session, config, on_event=None if config.monitor else _print_event
            )
            if gcs_bridge:
                view = station.view
                bridge = GcsBridge(
                    session, config.zenoh.swarm, gcs_bridge[0], gcs_bridge[1],
                    config.scenario.vehicle_ids, sim_time=lambda: view.t,
                    signing_key=config.signing_key,
                )  # fmt: skip
                announce_bridge(bridge)
            if config.monitor:
                live = _start_monitor(station)
            station.serve(request.event)
            return 0
        finally:
            if live is not None:
                live.stop()
                if station is not None and station.bad_input():
                    print(f"ground: bad input {station.bad_input()}", file=sys.stderr, flush=True)
            if bridge is not None:
                bridge.close()
            if station is not None:
                station.close()


def _start_monitor(station: GroundStation) -> Any:
    """The live monitor (rich) on stderr, redrawn from the station's view."""
    from rich.console import Console
    from rich.live import Live

    view, lock = station.view, station.lock

    def snapshot() -> Any:
        with lock:
            return view.render()

    live = Live(
        get_renderable=snapshot,
        console=Console(stderr=True),
        refresh_per_second=_MONITOR_HZ,
    )
    live.start()
    return live


# -- command line -------------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "The ground station: run the reconfiguration schedule, publish obstacles, monitor the swarm; or, with `formation NAME`, command a formation on the fly."
    add_ground_arguments(parser)
    add_clock_argument(parser, ("lockstep", "realtime", "free"), "lockstep", {
        "realtime": "as lockstep (the station is a participant; the real-time clock never waits)",
        "free": "follow the clock's ticks without taking part in lockstep (no token, no done reports)",
    })  # fmt: skip
    parser.add_argument("--no-lockstep", dest="clock", action="store_const", const="free",
                        help=argparse.SUPPRESS)  # the old spelling of --clock free  # fmt: skip
    bridge = parser.add_argument_group("GCS bridge (docs/bridge.md)")
    bridge.add_argument("--gcs", action="append", default=[], metavar="udp:HOST:PORT",
                        help="send the swarm's MAVLink to this ground station, repeatable (e.g. udp:127.0.0.1:14550)")  # fmt: skip
    bridge.add_argument("--gcs-listen", metavar="udp:HOST:PORT",
                        help="the bridge's UDP port; GCS peers that send to it are learned (default udp:127.0.0.1:0)")  # fmt: skip
    parser.add_argument("--watch", action="store_true",
                        help="only watch a running swarm (its own station commands it): the live monitor,"
                        " publishing nothing, no lockstep part (--swarm and --zenoh-connect name it)")  # fmt: skip
    add_signing_key_argument(
        bridge,
        "the bridge's: what a GCS sends must be signed with it; unsigned, badly signed"
        " and replayed frames are dropped and counted",
    )
    bridge.add_argument("--bridge-only", action="store_true",
                        help="run only the GCS bridge (no schedule, no lockstep; --scenario optional)")  # fmt: skip
    add_formation_parser(parser)


def run(args: argparse.Namespace) -> int:
    zenoh_options = options_from_args(args)
    if getattr(args, "bridge_only", False) and getattr(args, "ground_action", None) is None:
        return run_bridge_only(args, zenoh_options)
    if args.scenario is None:
        raise UserError(
            "the following arguments are required: --scenario (except with --bridge-only)"
        )
    lead = check_seconds(args.lead, "--lead")
    if getattr(args, "ground_action", None) == "formation":
        return run_formation(args, zenoh_options, lead)
    scenario = load_scenario(args.scenario)
    logging.basicConfig(level=logging.WARNING, format="ground: %(message)s", stream=sys.stderr)
    monitor = not args.quiet and sys.stderr.isatty()
    gcs = tuple(getattr(args, "gcs", ()))
    gcs_listen = getattr(args, "gcs_listen", None)
    bridge_addresses(gcs, gcs_listen)  # bad addresses: one line before anything starts
    signing_key = signing_key_from_args(getattr(args, "signing_key", None))
    watch = bool(getattr(args, "watch", False))
    return run_station(
        StationConfig(
            scenario,
            zenoh_options,
            lead,
            lockstep=args.clock != "free" and not watch,
            monitor=monitor,
            gcs=gcs,
            gcs_listen=gcs_listen,
            signing_key=signing_key,
            watch=watch,
        )
    )
