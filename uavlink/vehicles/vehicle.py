"""``uavlink vehicle``: one SITL vehicle behind a MAVLink 2 endpoint.

Wires the sans-IO endpoint (:mod:`uavlink.mavlink.endpoint`), the simulation shell
(:mod:`uavlink.vehicles.sim`) and a clock (:mod:`uavlink.process.pacing`) to a UDP socket on
loopback. The loop is ``serve I/O until the clock says the next tick is due → advance
physics → endpoint tick → send``; a lockstep clock can drive it unchanged (docs/swarm.md,
"One lockstep tick"). The options and their checks are :mod:`uavlink.vehicles.vehicle_config`'s.
See docs/vehicle.md.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import select
import socket
import sys
import threading
import time
from collections.abc import Sequence

from uavlink.bus.lockstep import Participant
from uavlink.bus.session import options_from_args, process_session
from uavlink.core.airframe import airframe_presets
from uavlink.errors import UserError
from uavlink.mavlink.endpoint import EndpointConfig, VehicleEndpoint
from uavlink.mavlink.events import AttitudeSetpoint
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.process.pacing import Clock, RealTimeClock
from uavlink.process.signals import install_stop_signals
from uavlink.vehicles.lockstep_clock import LockstepVehicleClock, MavlinkTee
from uavlink.vehicles.sim import VehicleSim
from uavlink.vehicles.vehicle_config import Address, VehicleConfig, config_from_args, configure

__all__ = [
    "UdpTransport",
    "configure",
    "run",
    "run_vehicle",
]

_log = logging.getLogger("uavlink.vehicle")


class UdpTransport:
    """Non-blocking UDP socket; sends every frame to recent peers and the ``--out`` targets."""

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
        self.peers: dict[Address, float] = {}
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
                with contextlib.suppress(BlockingIOError):
                    self._wake_r.recv(4096)
            if self.sock not in ready:
                return []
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
        if addr not in self.peers:
            _log.info("new peer udp:%s:%d", *addr)
        self.peers[addr] = time.monotonic()

    def send(self, frames: Sequence[bytes]) -> None:
        if not frames:
            return
        now = time.monotonic()
        for addr in [a for a, seen in self.peers.items() if now - seen > self.peer_timeout_s]:
            _log.info("peer udp:%s:%d went quiet", *addr)
            del self.peers[addr]
        targets = list(dict.fromkeys([*self.peers, *self.outs]))
        for frame in frames:
            for addr in targets:
                try:
                    self.sock.sendto(frame, addr)
                except OSError:
                    self.send_errors += 1

    def close(self) -> None:
        self.sock.close()
        self._wake_r.close()
        self._wake_w.close()


def run_vehicle(
    config: VehicleConfig,
    *,
    clock: Clock | None = None,
    transport: UdpTransport | None = None,
    stop: threading.Event | None = None,
    unix_epoch_s: float | None = None,
    tee: MavlinkTee | None = None,
) -> int:
    """Fly one vehicle until stopped (SIGINT/SIGTERM) or ``config.duration_s`` has passed.

    ``tee`` (a lockstep vehicle's): its frames also go onto Zenoh, for the log."""
    settings = config.settings or VehicleSettings(airframe=airframe_presets()["default"])
    clock = clock or RealTimeClock(config.speed)
    stop = stop or threading.Event()
    own_transport = transport is None
    transport = transport or UdpTransport(config.listen, config.outs, config.peer_timeout_s)
    t = clock.now()
    endpoint = VehicleEndpoint(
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
    sim = VehicleSim(config.initial_state, settings, substeps=config.physics_substeps)
    period = config.control_period_s
    listen = transport.address
    _log.info(
        "sysid %d listening on udp:%s:%d%s, %s, %s, speed %gx",
        config.sysid,
        listen[0],
        listen[1],
        "".join(f", out udp:{h}:{p}" for h, p in config.outs),
        endpoint.mode.value,
        "armed" if endpoint.armed else "disarmed",
        config.speed,
    )
    sim.update_control(endpoint.mode, endpoint.armed)

    def send(frames: list[bytes], t_s: float) -> None:
        transport.send(frames)
        if tee is not None:
            tee.sent(frames, t_s)

    send(endpoint.tick(t, sim.telemetry(t)), t)
    # The newest SET_ATTITUDE_TARGET time_boot_ms: a lockstep clock waits for the one of t_k.
    last_stamp_ms = [-1]
    if isinstance(clock, LockstepVehicleClock):
        clock.bind(
            lambda t_ms: endpoint.mode is not Mode.OFFBOARD or last_stamp_ms[0] >= t_ms,
            transport.wake,
        )
        clock.participant.ready()
    t0 = t
    period_ms = round(period * 1000)
    tick = 0
    try:
        while not stop.is_set():
            if config.duration_s is not None and t >= config.duration_s - 1e-9:
                break
            tick += 1
            t_next = t0 + tick * period_ms / 1000.0  # by tick count: no accumulated rounding
            while True:
                wait = clock.time_until(t_next)
                for data, addr in transport.receive(wait):
                    t_rx = min(clock.now(), t_next)
                    if endpoint.receive(data, t_rx) > 0:
                        transport.add_peer(addr)
                        if tee is not None:
                            tee.received(data, t_rx)
                    for event in endpoint.next_events():
                        if isinstance(event, AttitudeSetpoint) and event.stamp_ms is not None:
                            last_stamp_ms[0] = max(last_stamp_ms[0], event.stamp_ms)
                        sim.handle(event)
                    send(endpoint.data_to_send(), t_rx)
                if wait <= 0 or stop.is_set():
                    break
            # Zero-order hold over [t, t_next] of what the setpoints received until now ask for.
            sim.update_control(endpoint.mode, endpoint.armed)
            sim.advance(period)
            t = t_next
            frames = endpoint.tick(t, sim.telemetry(t))
            for event in endpoint.next_events():  # a failsafe changes the mode in tick()
                sim.handle(event)
            send(frames, t)
            clock.tick_done(t)
    finally:
        c = endpoint.counters
        _log.info(
            "sysid %d stopped at t=%.2f s: %d datagrams, %d frames, %d errors (%d signature),"
            " %d clock overruns, %d bad clock messages",
            config.sysid,
            t,
            c.datagrams,
            c.frames,
            c.errors,
            c.bad_signature,
            getattr(clock, "overruns", 0),
            getattr(getattr(clock, "participant", None), "bad_clock_messages", 0),
        )
        if own_transport:
            transport.close()
    return 0


# --- command line ------------------------------------------------------------------------


def _setup_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format=f"vehicle[{args.sysid}] %(levelname)s %(message)s",
    )


def run(args: argparse.Namespace) -> int:
    """``configure``'d arguments → run the vehicle (UserError for bad input)."""
    config = config_from_args(args)
    zenoh_options = options_from_args(args)
    _setup_logging(args)
    if args.clock == "free":  # no swarm clock, no Zenoh session
        stop = threading.Event()
        install_stop_signals(stop)
        return run_vehicle(config, stop=stop)
    setpoint_wait = args.setpoint_wait
    if setpoint_wait is None:
        setpoint_wait = 0.0 if args.clock == "realtime" else 2.0
    if not setpoint_wait >= 0:
        raise UserError(f"--setpoint-wait must not be negative, got {setpoint_wait:g}")
    period_ms = round(config.control_period_s * 1000)
    with process_session(zenoh_options) as (session, request):
        # Ticks in order from 0 at the period; the Participant refuses and counts anything else.
        participant = Participant(
            session, zenoh_options.swarm, "vehicle", config.sysid, period_s=period_ms / 1000
        )
        clock = LockstepVehicleClock(participant, period_ms, setpoint_wait_s=setpoint_wait)
        tee = MavlinkTee(session, zenoh_options.swarm, config.sysid)
        try:
            return run_vehicle(config, clock=clock, stop=request.event, tee=tee)
        finally:
            participant.close()
