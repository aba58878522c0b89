"""``uavlink ground``: the ground station (reconfiguration authority, obstacles, monitor).

Two modes share one command:

- ``uavlink ground --scenario X --swarm S`` runs the station. It publishes the scenario's
  reconfiguration schedule on ``ground/formation`` (one ``FormationCommand`` per schedule
  item, id = index + 1, as the batch engine logs them) ``--lead`` seconds of simulation
  time ahead of each ``t_start``, publishes ``obstacles``, answers both keys as Zenoh
  queryables for late joiners, adopts commands other processes publish, turns agents'
  ``status`` into ``ack`` events and vanished liveliness tokens into ``lost`` events, and
  shows a live monitor. It is a lockstep participant (role ``ground``, id 0).
- ``uavlink ground formation NAME --swarm S --scenario X [--at T | --in S]`` sends one
  command to a running swarm and waits for the station to adopt it.

The protocol is written down in docs/ground.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass
from typing import Any

import msgspec

from uavlink.bus.keys import key, parse_key, vehicle_key
from uavlink.bus.lockstep import Participant
from uavlink.bus.messages import (
    Clock,
    FormationCommand,
    GroundEvent,
    Link,
    Obstacles,
    Sphere,
    State,
    Status,
    decode,
    encode,
)
from uavlink.bus.session import (
    ZenohOptions,
    add_zenoh_arguments,
    close_session,
    declare_publisher,
    open_session,
    options_from_args,
    sim_time_attachment,
)
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR, add_clock_argument, exit_status_epilog
from uavlink.errors import UserError
from uavlink.ground.bridge import Bridge
from uavlink.ground.monitor import SwarmView, command_detail, valid_command, valid_state
from uavlink.process.addresses import parse_udp
from uavlink.process.signals import install_stop_signals
from uavlink.scenario import Scenario, load_scenario

__all__ = [
    "DEFAULT_LEAD_S",
    "FormationRequest",
    "GcsBridge",
    "StationConfig",
    "build_command",
    "configure",
    "obstacles_payload",
    "run",
    "run_bridge",
    "run_station",
    "scheduled_commands",
    "send_formation",
]

_log = logging.getLogger("uavlink.ground")

DEFAULT_LEAD_S = 2.0
ROLE, IDENT = "ground", 0
_POLL_S = 0.05
_MONITOR_HZ = 4


# -- commands from the scenario (pure) ----------------------------------------------------


def build_command(scenario: Scenario, ident: int, name: str, t_start: float) -> FormationCommand:
    """The ``FormationCommand`` for formation ``name`` from ``t_start`` (as the batch engine)."""
    offsets = scenario.formation_offsets(name)
    frame = scenario.formations[name].offsets_m
    p0, v0 = scenario.reference(t_start)
    return FormationCommand(
        id=ident,
        name=name,
        t_start=t_start,
        offsets={
            str(i): off.tolist() for i, off in zip(scenario.vehicle_ids, offsets, strict=True)
        },
        offsets_frame={str(i): list(frame[i]) for i in scenario.vehicle_ids},
        p0=p0.tolist(),
        v0=v0.tolist(),
    )


def scheduled_commands(scenario: Scenario) -> list[FormationCommand]:
    """One command per schedule item, id = schedule index + 1."""
    return [
        build_command(scenario, k + 1, item.formation, item.t_s)
        for k, item in enumerate(scenario.schedule)
    ]


def obstacles_payload(scenario: Scenario, t: float = 0.0) -> Obstacles:
    return Obstacles(
        t=t, spheres=[Sphere(c=list(o.centre_m), r=o.radius_m) for o in scenario.obstacles]
    )


def _check_seconds(value: float, option: str, *, positive: bool = False) -> float:
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise UserError(
            f"{option}: expected a finite number {'> 0' if positive else '>= 0'}, got {value}"
        )
    return value


# -- the station ----------------------------------------------------------------------------


@dataclass(frozen=True)
class StationConfig:
    scenario: Scenario
    zenoh: ZenohOptions
    lead_s: float = DEFAULT_LEAD_S
    lockstep: bool = True
    monitor: bool = False  # rich Live on stderr; otherwise one line per event
    gcs: tuple[str, ...] = ()  # --gcs udp:HOST:PORT: ground stations the bridge sends to
    gcs_listen: str | None = None  # --gcs-listen udp:HOST:PORT (default udp:127.0.0.1:0)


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
            sorted(scheduled_commands(config.scenario), key=lambda c: (c.t_start, c.id))
        )
        self.reserved_ids = {c.id for c in self.pending}
        self.view.pending_commands = len(self.pending)
        self.obstacles = obstacles_payload(config.scenario)
        self._outbox: deque[tuple[str, msgspec.Struct]] = deque()
        reliable = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self._pubs = {
            kind: session.declare_publisher(key(swarm, kind), **reliable)
            for kind in ("ground/formation", "ground/event", "obstacles")
        }
        self._entities: list[Any] = list(self._pubs.values())
        self._entities += [
            session.declare_subscriber(key(swarm, "ground/formation"), self._on_formation),
            session.declare_subscriber(key(swarm, "vehicle/*/state"), self._on_vehicle),
            session.declare_subscriber(key(swarm, "vehicle/*/status"), self._on_vehicle),
            session.declare_subscriber(key(swarm, "vehicle/*/link"), self._on_vehicle),
            session.declare_queryable(key(swarm, "ground/formation"), self._answer_formations),
            session.declare_queryable(key(swarm, "obstacles"), self._answer_obstacles),
            session.liveliness().declare_subscriber(
                key(swarm, "alive/**"), self._on_alive, history=True
            ),
        ]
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
        payload_type = {"state": State, "status": Status, "link": Link}[parsed.kind]
        msg = self._decode(sample, payload_type, parsed.kind)
        if msg is None:
            return
        with self.lock:
            if (
                msg.sysid != parsed.sysid
                or (isinstance(msg, State) and not valid_state(msg))
                or not self.view.in_sequence(parsed.kind, msg.sysid, msg.seq)
            ):
                self._count_bad(parsed.kind)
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
            if not valid_command(command, self.view.known_ids):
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
            self._pubs[kind].put(encode(payload), attachment=sim_time_attachment(t))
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
        """Command 1 and the obstacles, then follow the clock until the final tick or ``stop``."""
        self.issue_due(0.0)
        self.publish_obstacles()
        if self.config.lockstep:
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
        if self.config.lockstep:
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
    stop = stop or threading.Event()
    install_stop_signals(stop)
    gcs_bridge = (config.gcs or config.gcs_listen) and _bridge_from(config.gcs, config.gcs_listen)
    session = open_session(config.zenoh)
    station: GroundStation | None = None
    bridge: GcsBridge | None = None
    live = None
    try:
        station = GroundStation(session, config, on_event=None if config.monitor else _print_event)
        if gcs_bridge:
            view = station.view
            bridge = GcsBridge(
                session, config.zenoh.swarm, gcs_bridge[0], gcs_bridge[1],
                config.scenario.vehicle_ids, sim_time=lambda: view.t,
            )  # fmt: skip
            _announce(bridge)
        if config.monitor:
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
        station.serve(stop)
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
        close_session(session)


# -- the GCS bridge (I/O around ground.bridge.Bridge; docs/bridge.md) ------------------------


class GcsBridge:
    """One UDP socket for every ground station; Zenoh ``mavlink/down`` in, ``mavlink/up`` out.

    Zenoh delivers vehicle frames on its own threads (:meth:`_on_down` sends them on the
    socket); a reader thread routes what the GCS peers send. ``sim_time`` stamps the
    published frames; without it the bridge follows the swarm's ``clock``.
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        gcs: Iterable[tuple[str, int]] = (),
        vehicles: Iterable[int] = (),
        sim_time: Callable[[], float] | None = None,
    ) -> None:
        self.session = session
        self.swarm = swarm
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(listen)
        except OSError as exc:
            self.sock.close()
            raise UserError(f"--gcs-listen udp:{listen[0]}:{listen[1]}: {exc.strerror}") from None
        self.sock.settimeout(0.2)
        self.gcs = [self._resolve(a) for a in gcs]
        self.bridge = Bridge(vehicles, self.gcs)
        self.lock = threading.Lock()
        self._t = 0.0
        self._sim_time = sim_time or (lambda: self._t)
        self._pubs: dict[int, Any] = {}
        self._stop = threading.Event()
        self._entities: list[Any] = [
            session.declare_subscriber(key(swarm, "vehicle/*/mavlink/down"), self._on_down)
        ]
        if sim_time is None:
            self._entities.append(session.declare_subscriber(key(swarm, "clock"), self._on_clock))
        self._reader = threading.Thread(target=self._read_loop, name="gcs-bridge", daemon=True)
        self._reader.start()

    @staticmethod
    def _resolve(address: tuple[str, int]) -> tuple[str, int]:
        try:
            info = socket.getaddrinfo(address[0], address[1], socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise UserError(f"--gcs udp:{address[0]}:{address[1]}: {exc}") from None
        host, port = info[0][4][:2]
        return str(host), int(port)

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _on_clock(self, sample: Any) -> None:
        try:
            self._t = decode(sample.payload.to_bytes(), Clock).t
        except msgspec.MsgspecError:
            return

    def _on_down(self, sample: Any) -> None:
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.sysid is None:
            return
        frame = sample.payload.to_bytes()
        with self.lock:
            peers = self.bridge.from_vehicle(parsed.sysid, frame, time.monotonic())
        self._send(frame, peers)

    def _send(self, frame: bytes, peers: list[Hashable] | tuple[Hashable, ...]) -> None:
        for peer in peers:
            try:
                self.sock.sendto(frame, peer)  # type: ignore[call-overload]
            except OSError:  # a GCS that went away; UDP has nothing to retry
                _log.debug("sendto %s failed", peer, exc_info=True)

    def _publisher(self, sysid: int) -> Any:
        pub = self._pubs.get(sysid)
        if pub is None:
            pub = declare_publisher(self.session, vehicle_key(self.swarm, sysid, "mavlink/up"))
            self._pubs[sysid] = pub
            self._entities.append(pub)
        return pub

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            with self.lock:
                routes = self.bridge.from_gcs(addr[:2], data, time.monotonic())
            for route in routes:
                for sysid in route.vehicles:
                    self._publisher(sysid).put(
                        route.frame, attachment=sim_time_attachment(self._sim_time())
                    )
                self._send(route.frame, route.peers)

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=2.0)
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already
                _log.debug("undeclare failed", exc_info=True)
        self.sock.close()


def _bridge_from(
    config_gcs: tuple[str, ...], listen: str | None
) -> tuple[tuple[str, int], list[tuple[str, int]]]:
    address = parse_udp(listen, "--gcs-listen", listen=True) if listen else ("127.0.0.1", 0)
    return address, [parse_udp(a, "--gcs") for a in config_gcs]


def _announce(bridge: GcsBridge) -> None:
    host, port = bridge.address
    to = ", ".join(f"udp:{h}:{p}" for h, p in bridge.gcs) or "the GCS peers that send to it"
    print(f"ground: GCS bridge on udp:{host}:{port} -> {to}", file=sys.stderr, flush=True)


def run_bridge(
    zenoh: ZenohOptions,
    gcs: tuple[str, ...],
    listen: str | None = None,
    vehicles: Iterable[int] = (),
    stop: threading.Event | None = None,
) -> int:
    """Only the bridge (``uavlink ground --bridge-only``): until SIGINT/SIGTERM or ``stop``."""
    stop = stop or threading.Event()
    install_stop_signals(stop)
    address, targets = _bridge_from(gcs, listen)
    session = open_session(zenoh)
    bridge: GcsBridge | None = None
    try:
        bridge = GcsBridge(session, zenoh.swarm, address, targets, vehicles)
        _announce(bridge)
        while not stop.wait(0.2):
            pass
        c = bridge.bridge.counters
        print(
            f"ground: GCS bridge: {c.frames_down} frames to the GCS, {c.frames_up} from it, "
            f"{c.bad_datagrams} bad datagrams, {c.unknown_target} for unknown systems",
            file=sys.stderr,
        )
        return 0
    finally:
        if bridge is not None:
            bridge.close()
        close_session(session)


# -- the one-shot command --------------------------------------------------------------------


@dataclass(frozen=True)
class FormationRequest:
    scenario: Scenario
    zenoh: ZenohOptions
    name: str
    at_s: float | None = None  # absolute start time
    in_s: float | None = None  # start this long after the current sim time
    lead_s: float = DEFAULT_LEAD_S  # used when neither is given
    timeout_s: float = 5.0
    as_json: bool = False  # --json: the adopted command as one JSON object


def _matches(ev: GroundEvent, ident: int) -> bool:
    return ev.detail.startswith(f"formation {ident} ")


def send_formation(request: FormationRequest, out: Callable[[str], None] = print) -> int:
    """Learn the sim time, pick the next id, publish the command, wait for the station's event."""
    import zenoh

    swarm, sc, timeout = request.zenoh.swarm, request.scenario, request.timeout_s
    session = open_session(request.zenoh)
    cond = threading.Condition()
    latest: list[Clock] = []
    events: list[GroundEvent] = []

    def on_clock(sample: Any) -> None:
        try:
            tick = decode(sample.payload.to_bytes(), Clock)
        except msgspec.MsgspecError:
            return
        with cond:
            latest[:] = [tick]
            cond.notify_all()

    def on_event(sample: Any) -> None:
        try:
            ev = decode(sample.payload.to_bytes(), GroundEvent)
        except msgspec.MsgspecError:
            return
        with cond:
            events.append(ev)
            cond.notify_all()

    subs = [
        session.declare_subscriber(key(swarm, "clock"), on_clock),
        session.declare_subscriber(key(swarm, "ground/event"), on_event),
    ]
    try:
        with cond:
            if not cond.wait_for(lambda: latest, timeout=timeout):
                raise UserError(
                    f"no clock tick on {key(swarm, 'clock')} within {timeout:g} s: is the swarm running?"
                )
        ids = []
        replies = session.get(
            key(swarm, "ground/formation"),
            timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                ids.append(decode(reply.ok.payload.to_bytes(), FormationCommand).id)
            except msgspec.MsgspecError:
                continue
        if not ids:
            raise UserError(
                f"no ground station answered on {key(swarm, 'ground/formation')} within {timeout:g} s"
            )
        ident = max(*ids, len(sc.schedule)) + 1
        with cond:
            now = latest[0].t
        if request.at_s is not None:
            if request.at_s < now:
                raise UserError(
                    f"--at {request.at_s:g}: the simulation is already at t = {now:.3f} s"
                )
            t_start = request.at_s
        else:
            t_start = now + (request.lead_s if request.in_s is None else request.in_s)
        command = build_command(sc, ident, request.name, t_start)
        publisher = session.declare_publisher(
            key(swarm, "ground/formation"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        subs.append(publisher)
        publisher.put(encode(command), attachment=sim_time_attachment(now))
        with cond:
            cond.wait_for(lambda: any(_matches(ev, ident) for ev in events), timeout=timeout)
            answer = next((ev for ev in events if _matches(ev, ident)), None)
        if answer is None:
            raise UserError(
                f"{command_detail(command)} sent, but no ground station confirmed it within {timeout:g} s"
            )
        if answer.kind != "command":
            raise UserError(f"{command_detail(command)} not adopted: {answer.detail}")
        if request.as_json:
            out(
                json.dumps(
                    {"adopted": True, "sim_time": now, "command": msgspec.to_builtins(command)}
                )
            )
        else:
            out(
                f"{command_detail(command)} from t = {t_start:.3f} s (sim time now {now:.3f} s): adopted by the ground station"
            )
        return 0
    finally:
        for entity in subs:
            entity.undeclare()
        close_session(session)


# -- command line -------------------------------------------------------------------------------


FORMATION_EXIT_STATUS = (
    "0  the ground station adopted the command",
    "2  usage error (a bad option, an unknown formation); or no clock tick, no station"
    " answer within --timeout, or the station did not adopt the command",
)


class _ActionParsers(argparse._SubParsersAction):
    """Hands a ``--scenario`` given before ``formation`` to the one-shot parser, which
    requires one (``uavlink ground --scenario X formation NAME`` as well as after NAME)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        scenario = getattr(namespace, "scenario", None)
        given_after = any(v == "--scenario" or v.startswith("--scenario=") for v in values[1:])
        if values and values[0] == "formation" and scenario is not None and not given_after:
            values = [*values, "--scenario", scenario]
        super().__call__(parser, namespace, values, option_string)


def _add_shared(parser: argparse.ArgumentParser, *, one_shot: bool = False) -> None:
    if one_shot:  # `formation NAME`: argparse enforces it (given after `formation NAME`)
        parser.add_argument(
            "--scenario", required=True, metavar=SCENARIO_METAVAR, help=f"{SCENARIO_HELP} (required)"
        )  # fmt: skip
    else:
        parser.add_argument("--scenario", metavar=SCENARIO_METAVAR,
                            help=f"{SCENARIO_HELP} (required, except with --bridge-only)")  # fmt: skip
    parser.add_argument("--lead", type=float, default=DEFAULT_LEAD_S, metavar="S",
                        help=f"publish a command this many seconds of sim time before its start (default {DEFAULT_LEAD_S:g})")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no live monitor; one line per event")
    add_zenoh_arguments(parser)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "The ground station: run the reconfiguration schedule, publish obstacles, monitor the swarm; or, with `formation NAME`, command a formation on the fly."
    _add_shared(parser)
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
    bridge.add_argument("--bridge-only", action="store_true",
                        help="run only the GCS bridge (no schedule, no lockstep; --scenario optional)")  # fmt: skip
    sub = parser.add_subparsers(dest="ground_action", metavar="ACTION", action=_ActionParsers)
    one_shot = sub.add_parser("formation", help="command formation NAME on a running swarm and exit",
                              description="Command formation NAME on a running swarm: learn the sim time from the clock, pick the next id, publish, wait for the station to adopt it.",
                              epilog=exit_status_epilog(FORMATION_EXIT_STATUS),
                              formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    one_shot.add_argument("name", metavar="NAME", help="a formation of the scenario")
    when = one_shot.add_mutually_exclusive_group()
    when.add_argument(
        "--at", type=float, dest="at_s", metavar="T", help="start at simulation time T (s)"
    )
    when.add_argument(
        "--in",
        type=float,
        dest="in_s",
        metavar="S",
        help="start S seconds of sim time from now (default: --lead)",
    )
    one_shot.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="wall-clock wait for the clock and the station (default 5)",
    )
    one_shot.add_argument(
        "--json", action="store_true", help="print the adopted command as one JSON object"
    )
    _add_shared(one_shot, one_shot=True)
    # Options given before `formation` are parsed by the parent; keep them unless repeated
    # after it (argparse would otherwise overwrite them with the sub-parser's defaults).
    shared = {
        "lead",
        "quiet",
        "swarm",
        "zenoh_connect",
        "zenoh_listen",
        "zenoh_mode",
        "zenoh_config",
    }
    for action in one_shot._actions:
        if action.dest in shared:
            if action.help and "%(default)" in action.help:  # the help shows the real default
                action.help = action.help.replace("%(default)s", str(action.default))
            action.default = argparse.SUPPRESS


def run(args: argparse.Namespace) -> int:
    zenoh_options = options_from_args(args)
    if getattr(args, "bridge_only", False) and getattr(args, "ground_action", None) is None:
        if not args.gcs and not args.gcs_listen:
            raise UserError(
                "--bridge-only needs --gcs udp:HOST:PORT and/or --gcs-listen udp:HOST:PORT"
            )
        ids = load_scenario(args.scenario).vehicle_ids if args.scenario else []
        logging.basicConfig(level=logging.WARNING, format="ground: %(message)s", stream=sys.stderr)
        return run_bridge(zenoh_options, tuple(args.gcs), args.gcs_listen, ids)
    if args.scenario is None:
        raise UserError(
            "the following arguments are required: --scenario (except with --bridge-only)"
        )
    lead = _check_seconds(args.lead, "--lead")
    if getattr(args, "ground_action", None) == "formation":
        timeout = _check_seconds(args.timeout, "--timeout", positive=True)
        if args.at_s is not None:
            _check_seconds(args.at_s, "--at")
        if args.in_s is not None:
            _check_seconds(args.in_s, "--in")
        scenario = load_scenario(args.scenario)
        if args.name not in scenario.formations:
            raise UserError(
                f"unknown formation {args.name!r}; {scenario.name} has: {', '.join(scenario.formations)}"
            )
        request = FormationRequest(
            scenario, zenoh_options, args.name, args.at_s, args.in_s, lead, timeout, args.json
        )
        return send_formation(request)
    scenario = load_scenario(args.scenario)
    logging.basicConfig(level=logging.WARNING, format="ground: %(message)s", stream=sys.stderr)
    monitor = not args.quiet and sys.stderr.isatty()
    gcs = tuple(getattr(args, "gcs", ()))
    gcs_listen = getattr(args, "gcs_listen", None)
    _bridge_from(gcs, gcs_listen)  # bad addresses: one line before anything starts
    return run_station(
        StationConfig(scenario, zenoh_options, lead, args.clock != "free", monitor, gcs, gcs_listen)
    )
