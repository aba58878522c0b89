"""``uavlink vehicle``: one SITL vehicle behind a MAVLink 2 endpoint.

Wires the sans-IO endpoint (:mod:`uavlink.mavlink.endpoint`), the simulation shell
(:mod:`vehicles.sim`) and a clock (:mod:`uavlink.process.pacing`) to a UDP socket on
loopback. The loop is ``serve I/O until the clock says the next tick is due → advance
physics → endpoint tick → send``; a lockstep clock can drive it unchanged (docs/swarm.md,
"One lockstep tick"). The options and their checks are :mod:`vehicles.vehicle_config`'s.
See docs/vehicle.md.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import select
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from functools import partial

from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.lockstep import GoneTokens, Participant
from uavlink.bus.records import Records
from uavlink.bus.session import options_from_args, process_session
from uavlink.core.airframe import airframe_presets
from uavlink.core.envelope import envelope_problem
from uavlink.errors import UserError
from uavlink.mavlink.endpoint import EndpointConfig, VehicleEndpoint
from uavlink.mavlink.events import AccelerationSetpoint, AttitudeSetpoint, VelocitySetpoint
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.mavlink.telemetry import heartbeat_message
from uavlink.mavlink.wire import datagrams_of
from uavlink.process.addresses import ids_text
from uavlink.process.pacing import Clock, RealTimeClock
from uavlink.process.signals import install_stop_signals
from vehicles.lockstep_clock import LockstepVehicleClock, MavlinkTee, StatePublisher
from vehicles.sim import VehicleSim
from vehicles.vehicle_config import (
    Address,
    VehicleConfig,
    configs_from_args,
    configure,
    diverge_at,
)

__all__ = [
    "Flight",
    "UdpTransport",
    "configure",
    "fly",
    "run",
    "run_vehicle",
]

_log = logging.getLogger("uavlink.vehicle")

# The most peers a vehicle streams to at once (docs/vehicle.md, "Command line"): a GCS,
# MAVProxy, its agent and a few tools need a handful; 1,500 source ports must not make
# it stream to a thousand.
MAX_PEERS = 32


class UdpTransport:
    """Non-blocking UDP socket; sends every frame to recent peers (at most
    :data:`MAX_PEERS`) and the ``--out`` targets."""

    def __init__(
        self, listen: Address, outs: Sequence[Address] = (), peer_timeout_s: float = 10.0
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(listen)
        except OSError as exc:
            self.sock.close()
            raise UserError(
                f"cannot listen on udp:{listen[0]}:{listen[1]}: {exc.strerror or exc}"
            ) from exc
        self.sock.setblocking(False)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.outs = list(outs)
        self.peer_timeout_s = peer_timeout_s
        self.peers: dict[Address, float] = {}  # by when last heard, oldest first
        self.peers_dropped = 0  # peers dropped from a full table
        self.send_errors = 0

    @property
    def address(self) -> Address:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def receive(self, timeout_s: float, limit: int = 256) -> list[tuple[bytes, Address]]:
        """Datagrams that arrive within ``timeout_s`` (at most ``limit``)."""
        if timeout_s > 0:
            ready, _, _ = select.select([self.sock, self._wake_r], [], [], timeout_s)
            if self._wake_r in ready:
                self.clear_wake()
            if self.sock not in ready:
                return []
        return self.drain(limit)

    @property
    def wake_socket(self) -> socket.socket:
        """Readable after :meth:`wake` (for a ``select`` over several transports)."""
        return self._wake_r

    def clear_wake(self) -> None:
        with contextlib.suppress(BlockingIOError):
            self._wake_r.recv(4096)

    def drain(self, limit: int = 256) -> list[tuple[bytes, Address]]:
        """The datagrams waiting now (at most ``limit``), without blocking."""
        out: list[tuple[bytes, Address]] = []
        while len(out) < limit:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                continue
            out.append((data, (str(addr[0]), int(addr[1]))))
        return out

    def wake(self) -> None:
        """Interrupt a ``receive`` wait from another thread (a lockstep tick arrived)."""
        with contextlib.suppress(BlockingIOError, OSError):
            self._wake_w.send(b"\0")

    def add_peer(self, addr: Address) -> None:
        """``addr`` sent a valid frame: it gets telemetry (the table is kept in the order
        peers were last heard; past :data:`MAX_PEERS`, the one heard longest ago leaves)."""
        peers = self.peers
        if addr in peers:
            del peers[addr]  # (re-inserted last: the newest)
        else:
            _log.info("new peer udp:%s:%d", *addr)
            while len(peers) >= MAX_PEERS:
                oldest = next(iter(peers))
                del peers[oldest]
                self.peers_dropped += 1
                if self.peers_dropped == 1 or self.peers_dropped % 1000 == 0:
                    _log.warning("peer table full (%d): dropped udp:%s:%d, heard longest ago"
                                 " (%d dropped so far)", MAX_PEERS, *oldest, self.peers_dropped)  # fmt: skip
        peers[addr] = time.monotonic()

    def send(self, frames: Sequence[bytes]) -> None:
        """``frames`` to every peer and ``--out`` target, in as few datagrams as fit
        (docs/vehicle.md, "Datagrams")."""
        if not frames:
            return
        now = time.monotonic()
        for addr in [a for a, seen in self.peers.items() if now - seen > self.peer_timeout_s]:
            _log.info("peer udp:%s:%d went quiet", *addr)
            del self.peers[addr]
        targets = list(dict.fromkeys([*self.peers, *self.outs]))
        for datagram in datagrams_of(frames):
            for addr in targets:
                try:
                    self.sock.sendto(datagram, addr)
                except OSError:
                    self.send_errors += 1

    def close(self) -> None:
        self.sock.close()
        self._wake_r.close()
        self._wake_w.close()


class Flight:
    """One vehicle in a vehicle process's loop: its endpoint, simulation, transport and
    clock, and the loop's steps for it (:func:`fly`). ``tee`` (a lockstep vehicle's): its
    frames also go onto Zenoh, for the log."""

    def __init__(
        self,
        config: VehicleConfig,
        clock: Clock,
        transport: UdpTransport,
        *,
        unix_epoch_s: float | None = None,
        tee: MavlinkTee | None = None,
        state_out: StatePublisher | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.transport = transport
        self.tee = tee
        self.state_out = state_out  # --publish-state: its agent's state samples, by the vehicle
        settings = config.settings or VehicleSettings(airframe=airframe_presets()["default"])
        self.t = t = clock.now()
        self.endpoint = VehicleEndpoint(
            EndpointConfig(
                sysid=config.sysid,
                signing_key=config.signing_key,
                unix_epoch_s=time.time() - t if unix_epoch_s is None else unix_epoch_s,
            ),
            settings,
            mode=config.mode,
            armed=config.armed,
            t_s=t,
        )
        self.sim = VehicleSim(config.initial_state, settings, substeps=config.physics_substeps)
        self._t0 = t
        self._period_ms = round(config.control_period_s * 1000)
        self._tick = 0
        # The newest SET_ATTITUDE_TARGET time_boot_ms: a lockstep clock waits for the one of t_k.
        self._last_stamp_ms = -1
        self.crashed: str | None = None  # why it left its flight envelope (it flies no more)
        self._diverge_at = diverge_at(config.sysid)  # the test hook

    @property
    def finished(self) -> bool:
        duration = self.config.duration_s
        return self.crashed is not None or (duration is not None and self.t >= duration - 1e-9)

    @property
    def t_next(self) -> float:
        # by tick count: no accumulated rounding
        return self._t0 + (self._tick + 1) * self._period_ms / 1000.0

    def start(self) -> None:
        """Announce the vehicle (its first telemetry) and, in a swarm, join the clock."""
        config, endpoint, t = self.config, self.endpoint, self.t
        listen = self.transport.address
        _log.info(
            "sysid %d listening on udp:%s:%d%s, %s, %s, speed %gx",
            config.sysid, listen[0], listen[1], "".join(f", out udp:{h}:{p}" for h, p in config.outs),
            endpoint.mode.value, "armed" if endpoint.armed else "disarmed", config.speed,
        )  # fmt: skip
        self.sim.update_control(endpoint.mode, endpoint.armed)
        self._send(endpoint.tick(t, self.sim.telemetry(t), unix_s=time.time()), t)
        if isinstance(self.clock, LockstepVehicleClock):
            self.clock.bind(self._setpoint_ready)
            self.clock.participant.ready()

    def _setpoint_ready(self, t_ms: int) -> bool:
        return self.endpoint.mode is not Mode.OFFBOARD or self._last_stamp_ms >= t_ms

    def _send(self, frames: list[bytes], t_s: float) -> None:
        self.transport.send(frames)
        if self.tee is not None:
            self.tee.sent(frames, t_s)

    def wait_s(self) -> float:
        """Wall seconds until the next tick may be flown (0: now)."""
        wait = self.clock.time_until(self.t_next)
        out = self.state_out
        if (
            out is not None
            and out.published < self._tick
            and isinstance(self.clock, LockstepVehicleClock)
            and self.clock.granted >= self._tick
        ):
            # As an agent publishes it: the state of t_k once tick k is granted (the
            # software flying the vehicle needs only its telemetry, which came before).
            tel = self.sim.telemetry(self.t)
            out.publish(self._tick, self.t, tel.state[:3], tel.velocity_ned)
        return wait

    def serve(self, datagrams: Iterable[tuple[bytes, Address]]) -> None:
        """What the vehicle's socket brought: through the endpoint, answers sent."""
        endpoint, sim, tee = self.endpoint, self.sim, self.tee
        t_next = self.t_next
        for data, addr in datagrams:
            t_rx = min(self.clock.now(), t_next)
            if endpoint.receive(data, t_rx) > 0:
                self.transport.add_peer(addr)
                if tee is not None:
                    tee.received(data, t_rx)
            for event in endpoint.next_events():
                if (
                    isinstance(event, (AttitudeSetpoint, AccelerationSetpoint, VelocitySetpoint))
                    and event.stamp_ms is not None
                ):
                    self._last_stamp_ms = max(self._last_stamp_ms, event.stamp_ms)
                sim.handle(event)
            self._send(endpoint.data_to_send(), t_rx)
        clock = self.clock
        if tee is not None and (
            not isinstance(clock, LockstepVehicleClock) or clock.granted < self._tick
        ):  # the clock holds this vehicle (before tick 0, between windows): at once, so a
            tee.flush()  # GCS's exchange does not wait for the next tick; else step() does

    def fly_tick(self) -> bool:
        """Fly one tick: the zero-order hold over [t, t_next] of what the setpoints received
        until now ask for, then the new telemetry sent (:meth:`tick_done` puts the tee and
        reports the tick); False if the vehicle crashed in it (then it flies no more and
        reports nothing)."""
        endpoint, sim = self.endpoint, self.sim
        t_next = self.t_next
        sim.update_control(endpoint.mode, endpoint.armed)
        last = sim.state
        sim.advance(self.config.control_period_s)
        if self._diverge_at is not None and t_next >= self._diverge_at:
            sim.state = (math.nan,) * 6  # the test hook
        problem = envelope_problem(sim.state, sim.airframe)
        if problem is not None:
            sim.state = last
            self._crash(problem, t_next)
            return False
        self._tick += 1
        self.t = t_next
        frames = endpoint.tick(t_next, sim.telemetry(t_next), unix_s=time.time())
        for event in endpoint.next_events():  # a failsafe changes the mode in tick()
            sim.handle(event)
        self._send(frames, t_next)
        return True

    @property
    def tick(self) -> int:
        """The ticks flown."""
        return self._tick

    def tick_done(self, flush: bool = True) -> None:
        """After :meth:`fly_tick`: the tick's frames onto Zenoh (with ``flush``), its
        telemetry last, and the tick reported to the clock."""
        if flush and self.tee is not None:
            self.tee.flush()
        self.clock.tick_done(self.t)

    def _crash(self, problem: str, t: float) -> None:
        """The state left the flight envelope over (t − Δt, t]: the vehicle is declared
        crashed (docs/vehicle.md, "Divergence"). It says so (STATUSTEXT, a HEARTBEAT in
        MAV_STATE_FLIGHT_TERMINATION), keeps its last state inside the envelope, flies no
        more, and leaves the swarm's clock: its agent and the clock see it lost."""
        self.crashed = problem
        endpoint = self.endpoint
        _log.error("sysid %d diverged at t = %.3f s: %s; declared crashed",
                   self.config.sysid, t, problem)  # fmt: skip
        endpoint.statustext(mavlink.MAV_SEVERITY_EMERGENCY, f"crashed t={t:.2f}: {problem}")
        endpoint.send_message(
            heartbeat_message(endpoint.mode, endpoint.armed, mavlink.MAV_STATE_FLIGHT_TERMINATION)
        )
        self._send(endpoint.data_to_send(), self.t)
        if self.tee is not None:
            self.tee.flush()
        if isinstance(self.clock, LockstepVehicleClock):
            self.clock.participant.close()

    def log_stop(self) -> None:
        if self.tee is not None:  # what came after its last tick
            self.tee.flush()
        c = self.endpoint.counters
        _log.info(
            "sysid %d stopped at t=%.2f s: %d datagrams, %d frames, %d errors (%d signature),"
            " %d clock overruns, %d bad clock messages",
            self.config.sysid, self.t, c.datagrams, c.frames, c.errors, c.bad_signature,
            getattr(self.clock, "overruns", 0),
            getattr(getattr(self.clock, "participant", None), "bad_clock_messages", 0),
        )  # fmt: skip


Receive = Callable[[float], Iterable[tuple[Flight, list[tuple[bytes, Address]]]]]


def fly(flights: Sequence[Flight], receive: Receive, stop: threading.Event) -> None:
    """The loop of a vehicle process, over one or several vehicles: serve I/O until a
    vehicle's clock says its next tick is due, fly that tick, repeat; until ``stop`` or
    every vehicle has flown its ``duration_s``. Each vehicle keeps its own clock: in a
    lockstep swarm one waits for its agent's setpoint while the others fly on.
    ``receive(timeout_s)``: the datagrams that arrived, per vehicle."""
    for flight in flights:
        flight.start()
    while not stop.is_set():
        active = [f for f in flights if not f.finished]
        if not active:
            break
        waits = [f.wait_s() for f in active]
        for flight, datagrams in receive(max(0.0, min(waits))):
            flight.serve(datagrams)
        if stop.is_set():
            break
        # The due vehicles' telemetry first, then their tees and done reports: an agent
        # process waits for its vehicles' telemetry, not for their puts.
        flown = []
        for flight, wait in zip(active, waits, strict=True):
            if wait <= 0 and flight.fly_tick():
                flown.append(flight)
        if flown:
            # The tees' records are put once every vehicle of the process has flown the
            # tick (one put a tick, not one per vehicle whose setpoint came first); a
            # vehicle held by its clock puts them at once (Flight.serve).
            ticks = {f.tick for f in flights if not f.finished or f in flown}
            for flight in flown:
                flight.tick_done(flush=len(ticks) == 1)


def run_vehicle(
    config: VehicleConfig,
    *,
    clock: Clock | None = None,
    transport: UdpTransport | None = None,
    stop: threading.Event | None = None,
    unix_epoch_s: float | None = None,
    tee: MavlinkTee | None = None,
) -> int:
    """Fly one vehicle until stopped (SIGINT/SIGTERM) or ``config.duration_s`` has passed."""
    stop = stop or threading.Event()
    own_transport = transport is None
    transport = transport or UdpTransport(config.listen, config.outs, config.peer_timeout_s)
    flight = Flight(
        config, clock or RealTimeClock(config.speed), transport, unix_epoch_s=unix_epoch_s, tee=tee
    )
    try:
        fly([flight], lambda timeout_s: [(flight, transport.receive(timeout_s))], stop)
    finally:
        flight.log_stop()
        if own_transport:
            transport.close()
    return 0


def _receive_any(flights: Sequence[Flight], waker: UdpTransport) -> Receive:
    """``receive`` over several vehicles' sockets at once (one ``select``); ``waker``'s
    wake-up (a lockstep tick arrived) ends the wait."""
    by_socket = {f.transport.sock: f for f in flights}
    watched = [*by_socket, waker.wake_socket]

    def receive(timeout_s: float) -> list[tuple[Flight, list[tuple[bytes, Address]]]]:
        ready, _, _ = select.select(watched, [], [], timeout_s)
        out = []
        for sock in ready:
            flight = by_socket.get(sock)
            if flight is None:
                waker.clear_wake()
            else:
                out.append((flight, flight.transport.drain()))
        return out

    return receive


# --- command line ------------------------------------------------------------------------


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format=f"vehicle[{args.sysid}] %(levelname)s %(message)s",
    )


def run(args: argparse.Namespace) -> int:
    """``configure``'d arguments → fly the vehicle(s) (UserError for bad input)."""
    configs = configs_from_args(args)
    zenoh_options = options_from_args(args)
    _setup_logging(args)
    setpoint_wait = args.setpoint_wait
    if setpoint_wait is None:
        # lockstep: as long as its agent lives (docs/swarm.md "Determinism")
        setpoint_wait = 0.0 if args.clock == "realtime" else math.inf
    if not setpoint_wait >= 0:
        raise UserError(f"--setpoint-wait must not be negative, got {setpoint_wait:g}")
    transports: list[UdpTransport] = []
    try:
        for config in configs:  # every socket first: a port in use is one line, nothing flown
            transports.append(UdpTransport(config.listen, config.outs, config.peer_timeout_s))
        if args.publish_state and args.clock == "free":
            raise UserError("--publish-state needs a swarm clock: --clock lockstep or realtime")
        if args.clock == "free":  # no swarm clock, no Zenoh session
            stop = threading.Event()
            install_stop_signals(stop)
            clocks: list[Clock] = [RealTimeClock(c.speed) for c in configs]
            return _fly_all(configs, clocks, transports, [None] * len(configs), stop)
        period_ms = round(configs[0].control_period_s * 1000)
        ids = [c.sysid for c in configs]
        with process_session(zenoh_options) as (session, request):
            # Ticks in order from 0 at the period; the Participant refuses and counts the rest.
            participant = Participant(
                session, zenoh_options.swarm, "vehicle", ids, period_s=period_ms / 1000
            )
            participant.on_tick = lambda _tick: transports[0].wake()
            # An agent gone is not waited for (and the wait in progress ends at once).
            agents_gone = GoneTokens(session, zenoh_options.swarm, "agent", transports[0].wake)
            clocks = [
                LockstepVehicleClock(
                    participant.member(i),
                    period_ms,
                    setpoint_wait_s=setpoint_wait,
                    agent_gone=partial(agents_gone.__contains__, i),
                )
                for i in ids
            ]
            # one put of every vehicle's frames per tick (uavlink.bus.records)
            records = Records(session, zenoh_options.swarm, "vehicle", min(ids))
            tees = [MavlinkTee(records, i) for i in ids]
            states = [
                StatePublisher(session, zenoh_options.swarm, i) if args.publish_state else None
                for i in ids
            ]
            try:
                return _fly_all(
                    configs, clocks, transports, tees, request.event, states, compiled=True
                )
            finally:
                agents_gone.undeclare()
                participant.close()
    finally:
        for transport in transports:
            transport.close()


def _fly_all(
    configs: Sequence[VehicleConfig],
    clocks: Sequence[Clock],
    transports: Sequence[UdpTransport],
    tees: Sequence[MavlinkTee | None],
    stop: threading.Event,
    states: Sequence[StatePublisher | None] | None = None,
    *,
    compiled: bool = False,
) -> int:
    """The vehicles of one process in one loop, on one epoch: their ``SYSTEM_TIME``s agree.
    ``compiled`` (a swarm's): their RK4 compiled once it is loaded (:func:`_load_physics`)."""
    epoch = time.time()
    outs = states if states is not None else [None] * len(configs)
    flights = [
        Flight(config, clock, transport, unix_epoch_s=epoch - clock.now(), tee=tee, state_out=out)
        for config, clock, transport, tee, out in zip(
            configs, clocks, transports, tees, outs, strict=True
        )
    ]
    if compiled:
        _load_physics(flights)
    try:
        fly(flights, _receive_any(flights, transports[0]), stop)
    finally:
        for flight in flights:
            flight.log_stop()
    crashed = [f.config.sysid for f in flights if f.crashed is not None]
    if crashed:
        print(f"uavlink vehicle: vehicle {ids_text(crashed)} crashed (left its flight envelope)",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


def _load_physics(flights: Sequence[Flight]) -> None:
    """Load the compiled RK4 (numba and its cached code, ~0.7 s; a compile the first time
    a version runs) on a thread of its own, and hand it to the vehicles once it has flown a
    step: they fly the interpreted RK4 until then, the same bits, so their announcing
    themselves and the agents' set-up do not wait for it. If it cannot be loaded they fly
    on interpreted (a warning says why)."""

    def load() -> None:
        try:
            from uavlink.control.compiled import airframe_constants, vehicle_step

            sim = flights[0].sim
            vehicle_step(sim.state, (0.0, 0.0, 0.0), 0.02, airframe_constants(sim.airframe), 1)
        except Exception as exc:  # (numba missing or broken: slower, not wrong)
            _log.warning("the compiled physics could not be loaded (%s); flying interpreted", exc)
            return
        for flight in flights:
            flight.sim.use_compiled_physics(vehicle_step)

    threading.Thread(target=load, name="vehicle-physics", daemon=True).start()
