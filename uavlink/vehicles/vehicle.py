"""``uavlink vehicle``: one SITL vehicle behind a MAVLink 2 endpoint.

Wires the sans-IO endpoint (:mod:`uavlink.mavlink.endpoint`), the simulation shell
(:mod:`uavlink.vehicles.sim`) and a clock (:mod:`uavlink.process.pacing`) to a UDP socket on loopback. The
loop is ``serve I/O until the clock says the next tick is due → advance physics → endpoint
tick → send``; a lockstep clock can drive it unchanged (docs/swarm.md, "One lockstep tick").
See docs/vehicle.md.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import select
import socket
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uavlink.bus.session import add_zenoh_arguments, close_session, options_from_args
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR, add_clock_argument
from uavlink.core.airframe import Airframe, airframe_presets
from uavlink.errors import UserError
from uavlink.mavlink.endpoint import EndpointConfig, VehicleEndpoint
from uavlink.mavlink.events import AttitudeSetpoint
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.process.addresses import parse_udp
from uavlink.process.pacing import Clock, RealTimeClock
from uavlink.process.signals import install_stop_signals
from uavlink.vehicles.lockstep_clock import LockstepVehicleClock, MavlinkTee, open_lockstep_clock
from uavlink.vehicles.sim import VehicleSim

__all__ = [
    "UdpTransport",
    "VehicleConfig",
    "configure",
    "run",
    "run_vehicle",
]

_log = logging.getLogger("uavlink.vehicle")

DEFAULT_PORT_BASE = 14560
DEFAULT_INIT = (0.0, 0.0, 3000.0, 120.0, 0.0, 0.0)  # x, y, z m; V m/s; χ, γ rad
Address = tuple[str, int]


def _floats(text: str, count: int, option: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise UserError(f"{option}: expected {count} comma-separated finite numbers, got {text!r}")
    return values


@dataclass
class VehicleConfig:
    """Everything ``run_vehicle`` needs (built from the CLI or by a test)."""

    sysid: int
    listen: Address
    outs: list[Address] = field(default_factory=list)
    initial_state: tuple[float, ...] = DEFAULT_INIT
    settings: VehicleSettings | None = None
    control_period_s: float = 0.02
    physics_substeps: int = 2
    speed: float = 1.0
    signing_key: bytes | None = None
    armed: bool = True
    mode: Mode = Mode.CRUISE
    peer_timeout_s: float = 10.0  # wall seconds a silent peer keeps receiving telemetry
    duration_s: float | None = None  # simulation seconds, None = until signalled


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


def configure(parser: argparse.ArgumentParser) -> None:
    """Options of ``uavlink vehicle`` (docs/vehicle.md)."""
    parser.add_argument(
        "--sysid", type=int, required=True, help="MAVLink system id = vehicle id (1-255)"
    )
    parser.add_argument(
        "--listen",
        metavar="udp:HOST:PORT",
        help="listen address (default 127.0.0.1:PORT_BASE+SYSID)",
    )
    parser.add_argument(
        "--port-base",
        type=int,
        default=DEFAULT_PORT_BASE,
        help="default listen port is this + sysid (14560)",
    )
    parser.add_argument(
        "--out",
        metavar="udp:HOST:PORT",
        action="append",
        default=[],
        help="also push every frame here (repeatable; MAVSDK udpin://, a GCS on 14550)",
    )
    parser.add_argument(
        "--init",
        metavar="x,y,z,V,chi,gamma",
        help="initial state: metres (x north, y east, z up), m/s, degrees",
    )
    parser.add_argument(
        "--scenario",
        metavar=SCENARIO_METAVAR,
        help=f"take the initial state (and airframe, period) of SYSID from {SCENARIO_HELP}",
    )
    parser.add_argument(
        "--airframe",
        metavar="PRESET",
        help="airframe preset (default: the scenario's, else 'default')",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulation runs this many times faster than the wall clock",
    )
    parser.add_argument(
        "--period-ms",
        type=int,
        help="control period in whole milliseconds (default 20, or the scenario's)",
    )
    parser.add_argument(
        "--signing-key", metavar="HEX", help="MAVLink 2 signing key, 64 hex digits (32 bytes)"
    )
    parser.add_argument(
        "--home", metavar="LAT,LON,ALT", help="home position: degrees, degrees, metres AMSL"
    )
    arm = parser.add_mutually_exclusive_group()
    arm.add_argument(
        "--armed", dest="armed", action="store_true", default=True, help="start armed (default)"
    )
    arm.add_argument("--disarmed", dest="armed", action="store_false", help="start disarmed")
    parser.add_argument(
        "--mode",
        choices=[m.value for m in Mode],
        default=Mode.CRUISE.value,
        help="start mode (CRUISE)",
    )
    parser.add_argument(
        "--setpoint-timeout",
        type=float,
        metavar="S",
        help="OFFBOARD falls back to CRUISE after this many simulation seconds"
        " without a setpoint (1.0)",
    )
    parser.add_argument(
        "--peer-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="wall seconds a silent peer keeps receiving telemetry",
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after this many simulation seconds"
    )
    add_clock_argument(
        parser,
        ("free", "lockstep", "realtime"),
        "free",
        {"free": "pace by the wall clock alone (x --speed), no swarm clock"},
    )
    parser.add_argument(  # the old spelling of --clock lockstep
        "--lockstep", dest="clock", action="store_const", const="lockstep", help=argparse.SUPPRESS
    )
    parser.add_argument(
        "--setpoint-wait",
        type=float,
        metavar="S",
        help="with --clock lockstep or realtime, in OFFBOARD: wall seconds to wait for the"
        " setpoint of each tick (default 2 in lockstep, 0 = never wait in realtime)",
    )
    add_zenoh_arguments(parser)
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only")
    verbosity.add_argument("--verbose", "-v", action="store_true", help="debug output")


def _scenario_start(name: str, sysid: int) -> tuple[tuple[float, ...], Airframe, float, int]:
    try:
        from uavlink.scenario import load_scenario
    except ImportError as exc:
        raise UserError(
            f"--scenario needs uavlink.scenario, which is not available: {exc}"
        ) from exc
    scenario = load_scenario(name)
    ids = scenario.vehicle_ids() if callable(scenario.vehicle_ids) else scenario.vehicle_ids
    ids = list(ids)
    if sysid not in ids:
        raise UserError(f"--scenario {name}: no vehicle {sysid} (has {', '.join(map(str, ids))})")
    states = np.asarray(scenario.initial_states())
    row = states[ids.index(sysid)]
    return (
        tuple(float(v) for v in row),
        scenario.airframe,
        float(scenario.control_period_s),
        int(scenario.physics_substeps),
    )


def config_from_args(args: argparse.Namespace) -> VehicleConfig:
    """Validate the CLI options into a :class:`VehicleConfig` (UserError on bad input)."""
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid must be within 1..255, got {args.sysid}")
    if args.listen:
        listen = parse_udp(args.listen, "--listen", listen=True)
    else:
        port = args.port_base + args.sysid
        if not args.port_base >= 0 or port > 65535:
            raise UserError(
                f"--port-base {args.port_base} + sysid {args.sysid} is not a valid UDP port"
            )
        listen = ("127.0.0.1", port)
    outs = [parse_udp(o, "--out") for o in args.out]
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UserError(f"--speed must be a positive number, got {args.speed}")
    airframe: Airframe | None = None
    period, substeps = 0.02, 2
    initial: tuple[float, ...] = DEFAULT_INIT
    if args.scenario:
        initial, airframe, period, substeps = _scenario_start(args.scenario, args.sysid)
    if args.init:
        x, y, z, v, chi_deg, gamma_deg = _floats(args.init, 6, "--init")
        initial = (x, y, z, v, math.radians(chi_deg), math.radians(gamma_deg))
    if args.airframe:
        presets = airframe_presets()
        if args.airframe not in presets:
            raise UserError(
                f"--airframe: unknown preset {args.airframe!r} (have: {', '.join(sorted(presets))})"
            )
        airframe = presets[args.airframe]
    airframe = airframe or airframe_presets()["default"]
    if args.period_ms is not None:
        if not 1 <= args.period_ms <= 1000:
            raise UserError(f"--period-ms must be within 1..1000, got {args.period_ms}")
        period = args.period_ms / 1000.0
    settings = VehicleSettings(airframe=airframe)
    changes: dict[str, float] = {}
    if args.home:
        lat, lon, alt = _floats(args.home, 3, "--home")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise UserError(f"--home: latitude/longitude out of range: {args.home!r}")
        changes.update(home_lat_deg=lat, home_lon_deg=lon, home_alt_m=alt)
    if args.setpoint_timeout is not None:
        if not (math.isfinite(args.setpoint_timeout) and args.setpoint_timeout > 0):
            raise UserError(f"--setpoint-timeout must be positive, got {args.setpoint_timeout}")
        changes["setpoint_timeout_s"] = args.setpoint_timeout
    if changes:
        settings = dataclasses.replace(settings, **changes)  # type: ignore[arg-type]  # float fields
    key = None
    if args.signing_key is not None:
        try:
            key = bytes.fromhex(args.signing_key)
        except ValueError:
            key = b""
        if len(key) != 32:
            raise UserError("--signing-key must be 64 hex digits (a 32-byte key)")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    return VehicleConfig(
        sysid=args.sysid,
        listen=listen,
        outs=outs,
        initial_state=initial,
        settings=settings,
        control_period_s=period,
        physics_substeps=substeps,
        speed=args.speed,
        signing_key=key,
        armed=args.armed,
        mode=Mode(args.mode),
        peer_timeout_s=args.peer_timeout,
        duration_s=args.duration,
    )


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
    stop = threading.Event()
    install_stop_signals(stop)
    if args.clock == "free":
        return run_vehicle(config, stop=stop)
    setpoint_wait = args.setpoint_wait
    if setpoint_wait is None:
        setpoint_wait = 0.0 if args.clock == "realtime" else 2.0
    if not setpoint_wait >= 0:
        raise UserError(f"--setpoint-wait must not be negative, got {setpoint_wait:g}")
    clock, session = open_lockstep_clock(
        zenoh_options, config.sysid, round(config.control_period_s * 1000), setpoint_wait
    )
    tee = MavlinkTee(session, zenoh_options.swarm, config.sysid)
    try:
        return run_vehicle(config, clock=clock, stop=stop, tee=tee)
    finally:
        clock.participant.close()
        close_session(session)
