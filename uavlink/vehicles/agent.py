"""``uavlink agent``: one formation agent, the "companion computer" of one vehicle.

It talks MAVLink 2 over UDP to its vehicle (reads its parameters, makes sure it is in
OFFBOARD, reads its state from LOCAL_POSITION_NED telemetry), exchanges states with the
other agents over Zenoh, runs the control law (:mod:`uavlink.engines.agent_tick`) every clock tick
and sends the result as SET_ATTITUDE_TARGET. The vehicle itself tees the MAVLink it
exchanges with the agent onto Zenoh (``mavlink/down``, ``mavlink/up``: it stays in the log
when its agent dies); frames published on its ``mavlink/up`` by someone else (a
ground-station bridge) are forwarded to the vehicle. Whatever a peer sends over Zenoh is
validated at the edge, dropped and counted per kind in the ``status`` payload
(``bad_input``). See docs/swarm.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgspec
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.keys import key, parse_key, vehicle_key
from uavlink.bus.lockstep import Participant
from uavlink.bus.messages import FormationCommand, Obstacles, State, Status, decode, encode
from uavlink.bus.session import (
    add_zenoh_arguments,
    close_session,
    declare_publisher,
    open_session,
    options_from_args,
    sim_time_attachment,
)
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR, add_clock_argument
from uavlink.core.airframe import Airframe
from uavlink.engines.agent_tick import AgentCore, check_command, check_obstacles, check_state
from uavlink.errors import UserError
from uavlink.mavlink.endpoint import frame_source
from uavlink.mavlink.params import _AIRFRAME_PARAM_IDS
from uavlink.mavlink.states import CUSTOM_MODE, Mode
from uavlink.process.addresses import parse_udp
from uavlink.process.signals import install_stop_signals
from uavlink.scenario import Scenario, load_scenario

__all__ = ["AgentConfig", "configure", "run", "run_agent"]

_log = logging.getLogger("uavlink.agent")
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
DEFAULT_PORT_BASE = 14560
ATTITUDE_TYPE_MASK = 0b0000_0111  # ignore body roll/pitch/yaw rates: attitude + thrust
MAX_FRAME = 280  # the longest MAVLink 2 frame (signed, 255-byte payload)
MAX_PENDING = 4096  # samples/commands held before the agent's core exists


@dataclass
class AgentConfig:
    sysid: int
    scenario: Scenario
    vehicle: tuple[str, int]
    zenoh: Any
    tick_timeout_s: float = 2.0
    setup_timeout_s: float = 60.0
    realtime: bool = False  # real-time swarm: never wait for a neighbour sample


@dataclass
class _Telemetry:
    """What the agent knows from its vehicle (guarded by the link's lock)."""

    positions: dict[int, tuple[list[float], list[float]]] = field(
        default_factory=dict
    )  # time_boot_ms →
    params: dict[str, float] = field(default_factory=dict)
    param_count: int | None = None
    custom_mode: int | None = None
    heartbeats: int = 0
    acks: dict[int, int] = field(default_factory=dict)  # command → result
    last_heard: float = 0.0
    bad_frames: int = 0


class VehicleLink:
    """The agent's MAVLink side: UDP to the vehicle and its codec.

    Every frame it sends carries the next sequence number. Sends (from the tick loop, the
    heartbeat thread, Zenoh callbacks) are serialised by one lock; after :meth:`close`
    they are no-ops, so a late sender never writes to a closed socket.
    """

    def __init__(self, sysid: int, vehicle: tuple[str, int]) -> None:
        self.sysid = sysid
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=COMPANION_COMPONENT)
        self.codec.robust_parsing = True
        self.cond = threading.Condition()
        self.telemetry = _Telemetry()
        self.send_errors = 0
        self._send_lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="agent-mavlink", daemon=True)
        self._reader.start()

    # -- sending --------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        """Pack ``msg`` with the next sequence number and send it (a no-op once closed)."""
        with self._send_lock:
            if self._closed:
                return
            frame = msg.pack(self.codec)
            self.codec.seq = (self.codec.seq + 1) % 256
            self._sendto(frame)

    def forward(self, frame: bytes) -> None:
        """A frame someone else published on our ``mavlink/up``: pass it to the vehicle."""
        with self._send_lock:
            if not self._closed:
                self._sendto(frame)

    def _sendto(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.vehicle)
        except OSError:  # e.g. ICMP port unreachable: the vehicle is gone (counted)
            self.send_errors += 1

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK (result, or None on timeout)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        with self.cond:
            self.telemetry.acks.pop(command, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.codec.command_long_encode(self.sysid, 1, command, 0, *p))
            with self.cond:
                if self.cond.wait_for(lambda: command in self.telemetry.acks, timeout=0.5):
                    return self.telemetry.acks[command]
        return None

    # -- receiving ------------------------------------------------------------------------

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            if addr != self.vehicle:
                continue
            try:
                messages = self.codec.parse_buffer(data) or []
            except Exception:  # a peer's bad bytes never escape (counted)
                self.telemetry.bad_frames += 1
                continue
            with self.cond:
                for msg in messages:
                    self._on_message(msg)
                self.telemetry.last_heard = time.monotonic()
                self.cond.notify_all()

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.telemetry.bad_frames += 1
            return
        if msg.get_srcSystem() != self.sysid:
            return
        tel = self.telemetry
        if kind == "LOCAL_POSITION_NED":
            values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if all(math.isfinite(x) for x in values):
                tel.positions[msg.time_boot_ms] = (
                    [msg.x, msg.y, -msg.z],
                    [msg.vx, msg.vy, -msg.vz],
                )
                if len(tel.positions) > 256:
                    for old in sorted(tel.positions)[:-128]:
                        del tel.positions[old]
        elif kind == "HEARTBEAT":
            tel.custom_mode = msg.custom_mode
            tel.heartbeats += 1
        elif kind == "PARAM_VALUE":
            tel.params[msg.param_id] = float(msg.param_value)
            tel.param_count = msg.param_count
        elif kind == "COMMAND_ACK":
            tel.acks[msg.command] = msg.result
        elif kind == "STATUSTEXT":
            _log.info("vehicle %d says: %s", self.sysid, msg.text)

    def wait_position(
        self, time_ms: int, timeout_s: float
    ) -> tuple[list[float], list[float]] | None:
        """LOCAL_POSITION_NED stamped ``time_ms`` (asks for it again if it is late)."""
        deadline = time.monotonic() + timeout_s
        asked = False
        with self.cond:
            while True:
                found = self.telemetry.positions.get(time_ms)
                if found is not None:
                    return found
                if any(t > time_ms for t in self.telemetry.positions):
                    return None  # the vehicle has moved past t (it was not waiting for us)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                if not asked and remaining < timeout_s - 0.05:
                    asked = True  # a lost datagram, or the stream is not aligned: request one
                    self.send(self.codec.command_long_encode(
                        self.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0,
                    ))  # fmt: skip
                self.cond.wait(min(remaining, 0.05))

    def newest_position(
        self, max_age_s: float = 1.0
    ) -> tuple[int, list[float], list[float]] | None:
        """The newest LOCAL_POSITION_NED (time_boot_ms, p, v) if the vehicle spoke lately."""
        with self.cond:
            if (
                not self.telemetry.positions
                or time.monotonic() - self.telemetry.last_heard > max_age_s
            ):
                return None
            newest = max(self.telemetry.positions)
            p, v = self.telemetry.positions[newest]
            return newest, p, v

    def close(self) -> None:
        """Stop the reader, then close the socket; later sends are no-ops."""
        self._stop.set()
        self._reader.join(timeout=5.0)
        with self._send_lock:
            self._closed = True
            self.sock.close()


def _read_airframe(link: VehicleLink, timeout_s: float) -> Airframe:
    """The vehicle's airframe from its parameters (PARAM_REQUEST_LIST, then reads of gaps)."""
    deadline = time.monotonic() + timeout_s
    link.send(link.codec.param_request_list_encode(link.sysid, 1))
    wanted = set(_AIRFRAME_PARAM_IDS.values())
    while time.monotonic() < deadline:
        with link.cond:
            link.cond.wait_for(lambda: wanted <= set(link.telemetry.params), timeout=1.0)
            missing = wanted - set(link.telemetry.params)
        if not missing:
            break
        for pid in sorted(missing):
            link.send(link.codec.param_request_read_encode(link.sysid, 1, pid.encode(), -1))
    else:
        raise UserError(
            f"vehicle {link.sysid} did not send its airframe parameters within {timeout_s:g} s"
        )
    params = link.telemetry.params
    values = {name: params[pid] for name, pid in _AIRFRAME_PARAM_IDS.items()}
    return Airframe(**values)  # type: ignore[arg-type]  # every field but `name` is a float


class Agent:
    """The running agent: owns the core, the vehicle link, the Zenoh entities."""

    def __init__(self, config: AgentConfig, session: Any) -> None:
        self.config = config
        self.session = session
        sc = config.scenario
        self.swarm = config.zenoh.swarm
        self.sysid = config.sysid
        self.link = VehicleLink(config.sysid, config.vehicle)
        self.core: AgentCore | None = None
        self.lock = threading.Condition()
        # A peer's bad input, dropped and counted per kind (reported in the status payload).
        self.bad_input: dict[str, int] = {}
        self._count_lock = threading.Lock()
        self._newest_seq: dict[int, int] = {}  # per neighbour: its states come in seq order
        self._heartbeat_stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self.deadline_misses = 0
        self.errors: list[str] = []
        self._pending_samples: list[tuple[int, int, list[float], list[float]]] = []
        self._pending_commands: list[FormationCommand] = []
        self._obstacles: Obstacles | None = None
        self._entities: list[Any] = []
        self._publishers = {
            kind: declare_publisher(session, vehicle_key(self.swarm, self.sysid, kind))
            for kind in ("state", "control", "link", "status")
        }
        self._entities.append(
            session.declare_subscriber(key(self.swarm, "vehicle/*/state"), self._on_state)
        )
        self._entities.append(
            session.declare_subscriber(key(self.swarm, "ground/formation"), self._on_formation)
        )
        self._entities.append(
            session.declare_subscriber(key(self.swarm, "obstacles"), self._on_obstacles)
        )
        import zenoh

        self._entities.append(
            session.declare_subscriber(
                vehicle_key(self.swarm, self.sysid, "mavlink/up"),
                self._on_mavlink_up,
                allowed_origin=zenoh.Locality.REMOTE,
            )
        )
        # Ticks in order from 0 at the scenario's period; the Participant refuses and counts
        # anything else (a forged or corrupt clock message).
        self.participant = Participant(
            session, self.swarm, "agent", self.sysid, period_s=sc.period_ms / 1000.0
        )
        # Neighbours not worth waiting for: their agent's token is gone, or they missed
        # three ticks in a row (cleared by their next sample).
        self._gone: set[int] = set()
        self._stale: dict[int, int] = {}
        self._entities.append(
            session.liveliness().declare_subscriber(
                key(self.swarm, "alive/agent/*"), self._on_alive, history=True
            )
        )
        self.status_seq = 0
        self._last_status: tuple[Any, ...] | None = None

    # -- bad input ------------------------------------------------------------------------

    def _bad(self, kind: str, why: str) -> None:
        """Count one dropped input of ``kind`` (a Zenoh key's kind, or ``clock``)."""
        with self._count_lock:
            n = self.bad_input.get(kind, 0) + 1
            self.bad_input[kind] = n
        if n == 1 or n % 1000 == 0:  # say it once, then every thousandth
            _log.warning("agent %d: dropped bad %s input (%d so far): %s", self.sysid, kind, n, why)

    def bad_input_counts(self) -> dict[str, int]:
        """Per kind, the inputs dropped so far; ``clock`` includes the Participant's count
        of undecodable or rejected clock messages, ``vehicle`` the vehicle's bad frames."""
        with self._count_lock:
            counts = dict(self.bad_input)
        clock = counts.get("clock", 0) + self.participant.bad_clock_messages
        if clock:
            counts["clock"] = clock
        if self.link.telemetry.bad_frames:
            counts["vehicle"] = self.link.telemetry.bad_frames
        return dict(sorted(counts.items()))

    @property
    def bad_payloads(self) -> int:
        return sum(self.bad_input_counts().values())

    # -- Zenoh callbacks (never raise: a peer's bad payload is dropped and counted) -------

    def _guarded(self, kind: str, handler: Any, sample: Any) -> None:
        try:
            handler(sample)
        except Exception as exc:  # a payload that got past validation: still never fatal
            _log.debug("agent %d: %s handler failed", self.sysid, kind, exc_info=True)
            self._bad(kind, f"{type(exc).__name__}: {exc}")

    def _on_state(self, sample: Any) -> None:
        self._guarded("state", self._take_state, sample)

    def _take_state(self, sample: Any) -> None:
        try:
            state = decode(sample.payload.to_bytes(), State)
        except msgspec.MsgspecError as exc:
            self._bad("state", str(exc))
            return
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.sysid != state.sysid:
            self._bad("state", f"sysid {state.sysid} on key {str(sample.key_expr)[:80]}")
            return
        problem = check_state(state, self.config.scenario)
        if problem is not None:
            self._bad("state", problem)
            return
        if state.sysid == self.sysid:
            return  # our own publication
        with self.lock:
            newest = self._newest_seq.get(state.sysid, -1)
            if state.seq <= newest:  # a repeat or an older one: the first sample stays
                self._bad("state", f"seq {state.seq} of {state.sysid} after seq {newest}")
                return
            self._newest_seq[state.sysid] = state.seq
            if self.core is None:
                if len(self._pending_samples) >= MAX_PENDING:
                    self._bad("state", "too many samples before the agent is ready")
                    return
                self._pending_samples.append((state.sysid, state.seq, state.p, state.v))
            else:
                self.core.add_sample(state.sysid, state.seq, state.p, state.v)
            self._stale.pop(state.sysid, None)
            self.lock.notify_all()

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        ident = str(sample.key_expr).rsplit("/", 1)[-1]
        if not ident.isdigit():
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._gone.add(int(ident))
            else:
                self._gone.discard(int(ident))
            self.lock.notify_all()

    def _on_formation(self, sample: Any) -> None:
        self._guarded("formation", self._take_formation, sample)

    def _take_formation(self, sample: Any) -> None:
        try:
            command = decode(sample.payload.to_bytes(), FormationCommand)
        except msgspec.MsgspecError as exc:
            self._bad("formation", str(exc))
            return
        problem = check_command(command, self.config.scenario)
        if problem is not None:
            self._bad("formation", problem)
            return
        with self.lock:
            if self.core is None:
                if len(self._pending_commands) >= MAX_PENDING:
                    self._bad("formation", "too many commands before the agent is ready")
                    return
                self._pending_commands.append(command)
            elif not self.core.add_command(command):
                self._bad("formation", f"command {command.id} lacks offsets this agent needs")
            self.lock.notify_all()

    def _on_obstacles(self, sample: Any) -> None:
        self._guarded("obstacles", self._take_obstacles, sample)

    def _take_obstacles(self, sample: Any) -> None:
        try:
            obstacles = decode(sample.payload.to_bytes(), Obstacles)
        except msgspec.MsgspecError as exc:
            self._bad("obstacles", str(exc))
            return
        problem = check_obstacles(obstacles)
        if problem is not None:
            self._bad("obstacles", problem)
            return
        with self.lock:
            self._obstacles = obstacles
            if self.core is not None:
                self.core.set_obstacles(obstacles)

    def _on_mavlink_up(self, sample: Any) -> None:
        self._guarded("mavlink/up", self._take_mavlink_up, sample)

    def _take_mavlink_up(self, sample: Any) -> None:
        frame = sample.payload.to_bytes()
        source = frame_source(frame)
        if source is None or not 0 < len(frame) <= MAX_FRAME:
            self._bad("mavlink/up", f"not a MAVLink frame ({len(frame)} bytes)")
            return
        if source == (self.sysid, COMPANION_COMPONENT):
            return  # our own frame, teed back by the vehicle: never sent twice
        self.link.forward(frame)

    # -- setup ----------------------------------------------------------------------------

    def _heartbeat_loop(self, stop: threading.Event) -> None:
        while not self._heartbeat_stop.wait(1.0) and not stop.is_set():
            self.link.send(self.link.codec.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE,
            ))  # fmt: skip

    def setup(self, stop: threading.Event) -> None:
        cfg = self.config
        link = self.link
        deadline = time.monotonic() + cfg.setup_timeout_s
        with link.cond:
            while link.telemetry.heartbeats == 0:
                if time.monotonic() > deadline or stop.is_set():
                    raise UserError(
                        f"no heartbeat from vehicle {self.sysid} at udp:{cfg.vehicle[0]}:{cfg.vehicle[1]}"
                    )
                # Ask for one: a lockstep vehicle waiting for tick 0 streams nothing yet.
                link.send(
                    link.codec.heartbeat_encode(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                )
                link.send(link.codec.command_long_encode(
                    self.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0,
                ))  # fmt: skip
                link.cond.wait(0.5)
        self._heartbeat = threading.Thread(
            target=self._heartbeat_loop, args=(stop,), name="agent-heartbeat", daemon=True
        )
        self._heartbeat.start()
        airframe = _read_airframe(link, cfg.setup_timeout_s)
        period_us = cfg.scenario.period_ms * 1000
        result = link.command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            period_us,
        )
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise UserError(
                f"vehicle {self.sysid} refused a LOCAL_POSITION_NED interval of {period_us} µs ({result})"
            )
        # The start state: a vehicle waiting for tick 0 streams nothing, so ask for it.
        start = link.wait_position(0, 0.0)
        deadline = time.monotonic() + cfg.setup_timeout_s
        while start is None and time.monotonic() < deadline and not stop.is_set():
            link.send(link.codec.command_long_encode(
                self.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0,
            ))  # fmt: skip
            with link.cond:
                link.cond.wait_for(lambda: bool(link.telemetry.positions), timeout=0.5)
                start = next(iter(link.telemetry.positions.values()), None)
        core = AgentCore(cfg.scenario, self.sysid, airframe)
        with self.lock:
            self.core = core
            for cmd in self._pending_commands:
                if not core.add_command(cmd):
                    self._bad("formation", f"command {cmd.id} lacks offsets this agent needs")
            for sender, seq, p, v in self._pending_samples:
                core.add_sample(sender, seq, p, v)
            self._pending_commands.clear()
            self._pending_samples.clear()
            if self._obstacles is not None:
                core.set_obstacles(self._obstacles)
        self._query_ground()
        with self.lock:
            while not core.commands:
                if stop.is_set():
                    return
                if not self.lock.wait(5.0):
                    _log.info(
                        "agent %d: waiting for the ground station's first formation command",
                        self.sysid,
                    )
                    self._query_ground()
        _log.info(
            "agent %d ready: vehicle %s, %d neighbours",
            self.sysid,
            "OFFBOARD" if self._offboard() else "not OFFBOARD",
            len(core.senders),
        )

    def _query_ground(self) -> None:
        import zenoh

        for kind, handler in (
            ("ground/formation", self._on_formation),
            ("obstacles", self._on_obstacles),
        ):
            try:
                # Every reply to ground/formation has the same key: no consolidation, or
                # Zenoh would keep only one of them.
                replies = self.session.get(
                    key(self.swarm, kind), timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE
                )
                for reply in replies:
                    if reply.ok is not None:
                        handler(reply.ok)
            except Exception:  # no queryable yet: the subscription will catch the publication
                _log.debug("query %s failed", kind, exc_info=True)

    def _offboard(self) -> bool:
        return self.link.telemetry.custom_mode == CUSTOM_MODE[Mode.OFFBOARD]

    # -- the tick loop --------------------------------------------------------------------

    def _publish(self, kind: str, payload: msgspec.Struct, t: float) -> None:
        self._publishers[kind].put(encode(payload), attachment=sim_time_attachment(t))

    def _publish_status(self, tick: int, t: float, formation_id: int, force: bool = False) -> None:
        mode = (
            "OFFBOARD"
            if self._offboard()
            else ("CRUISE" if self.link.telemetry.custom_mode is not None else "UNKNOWN")
        )
        bad_input = self.bad_input_counts()
        now = (formation_id, mode, len(self.errors), tuple(bad_input.items()))
        if not force and now == self._last_status and tick % 50:
            return  # unchanged: once a second at the default period
        self._last_status = now
        status = Status(sysid=self.sysid, seq=self.status_seq, t=t, formation_id=formation_id, mode=mode,
                        errors=list(self.errors[-5:]), deadline_misses=self.deadline_misses,
                        bad_input=bad_input)  # fmt: skip
        self.status_seq += 1
        self._publish("status", status, t)

    def run_ticks(self, stop: threading.Event) -> int:
        core = self.core
        assert core is not None
        cfg = self.config
        link = self.link
        self.participant.ready()
        formation_id = 0
        vehicle_lost = False
        while not stop.is_set():
            tick = self.participant.next_tick(timeout_s=0.5)
            if tick is None:
                continue
            k, t = tick.tick, tick.t
            if not vehicle_lost:
                wait_s = cfg.tick_timeout_s
            else:  # a lost vehicle that is silent is not waited for at all
                wait_s = 0.05 if time.monotonic() - link.telemetry.last_heard < 1.0 else 0.0
            own = link.wait_position(round(t * 1000), wait_s)
            t_state = t
            if own is None and cfg.realtime:  # real time: a late sample is not a lost link
                newest = link.newest_position()
                if newest is not None:
                    t_state, own = newest[0] / 1000.0, (newest[1], newest[2])
            if own is None:
                if not vehicle_lost:
                    vehicle_lost = True
                    self.errors.append(f"vehicle link lost at t={t:.2f} s")
                    _log.warning(
                        "agent %d: no telemetry from vehicle %d for t = %.2f s: link lost",
                        self.sysid,
                        self.sysid,
                        t,
                    )
                with self.lock:
                    core.plan(k)
                self.deadline_misses += 1
                self._publish_status(k, t, formation_id, force=True)
                self.participant.done(k, self.deadline_misses)
                if tick.final:
                    break
                continue
            if vehicle_lost:
                vehicle_lost = False
                self.errors.append(f"vehicle link back at t={t:.2f} s")
            p, v = own
            self._publish("state", State(sysid=self.sysid, seq=k, t=t_state, p=p, v=v), t)
            if tick.final:  # the end state, as the batch engine logs it: nothing to command
                self.participant.done(k, self.deadline_misses)
                break
            with self.lock:
                needed = core.plan(k)
                if not cfg.realtime:  # lockstep: wait for the samples by timestamp
                    self._wait_samples(core, needed, stop)
                result = core.step(k, p, v)
            if result is not None:
                formation_id = result.formation_id
                q = [float(x) for x in result.q]
                link.send(link.codec.set_attitude_target_encode(
                    round(t * 1000), self.sysid, 1, ATTITUDE_TYPE_MASK, q, 0.0, 0.0, 0.0, result.thrust,
                ))  # fmt: skip
                if not self._offboard():
                    link.send(link.codec.command_long_encode(
                        self.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CUSTOM_MODE[Mode.OFFBOARD], 0, 0, 0, 0, 0,
                    ))  # fmt: skip
                self._publish("control", result.control, t)
                self._publish("link", result.link, t)
            self._publish_status(k, t, formation_id)
            self.participant.done(k, self.deadline_misses)
            if tick.final:
                break
        return 0

    def _wait_samples(
        self, core: AgentCore, needed: list[tuple[int, int]], stop: threading.Event
    ) -> None:
        """Wait (lock held) for the neighbour samples ``needed``, except from neighbours that
        are gone or stale; a timeout is a deadline miss and marks the laggards stale."""
        deadline = time.monotonic() + self.config.tick_timeout_s
        while not stop.is_set():
            missing = [
                (j, s)
                for j, s in core.missing(needed)
                if j not in self._gone and self._stale.get(j, 0) < 3
            ]
            if not missing:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.deadline_misses += 1
                for j, _ in missing:
                    self._stale[j] = self._stale.get(j, 0) + 1
                    if self._stale[j] == 3:
                        self.errors.append(f"neighbour {j} silent")
                        _log.warning(
                            "agent %d: neighbour %d is silent; not waiting for it", self.sysid, j
                        )
                return
            self.lock.wait(remaining)

    def close(self) -> None:
        """Stop the senders (heartbeat thread, Zenoh callbacks), then close the link."""
        self._heartbeat_stop.set()
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:
                _log.debug("undeclare failed", exc_info=True)
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=5.0)
        self.participant.close()
        self.link.close()


def run_agent(config: AgentConfig, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    session = open_session(config.zenoh)
    agent = Agent(config, session)
    try:
        agent.setup(stop)
        if stop.is_set():
            return 0
        return agent.run_ticks(stop)
    finally:
        _log.info(
            "agent %d: %d deadline misses, bad input %s",
            config.sysid, agent.deadline_misses, agent.bad_input_counts() or "none",
        )  # fmt: skip
        agent.close()
        close_session(session)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sysid", type=int, required=True, help="vehicle id (MAVLink system id 1-255)"
    )
    parser.add_argument(
        "--scenario",
        required=True,
        metavar=SCENARIO_METAVAR,
        help=f"{SCENARIO_HELP}: gains, topology, delay, period (required)",
    )
    parser.add_argument(
        "--vehicle",
        metavar="udp:HOST:PORT",
        help="the vehicle's MAVLink address (default 127.0.0.1:PORT_BASE+N)",
    )
    parser.add_argument(
        "--port-base",
        type=int,
        default=DEFAULT_PORT_BASE,
        help="vehicle port base (default %(default)s)",
    )
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--tick-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="wall seconds to wait for telemetry or a neighbour sample (default 2)",
    )
    add_clock_argument(
        parser,
        ("lockstep", "realtime"),
        "lockstep",
        {
            "realtime": "follow the swarm clock of a real-time swarm: use the neighbour samples"
            " that have arrived, never wait for one"
        },
    )
    parser.add_argument(  # the old spelling of --clock realtime
        "--realtime", dest="clock", action="store_const", const="realtime", help=argparse.SUPPRESS
    )
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only")
    verbosity.add_argument("--verbose", "-v", action="store_true", help="debug output")
    add_zenoh_arguments(parser)


def _config_from_args(args: argparse.Namespace) -> AgentConfig:
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid must be 1-255, got {args.sysid}")
    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    if args.sysid not in scenario.vehicle_ids:
        raise UserError(
            f"--sysid {args.sysid}: not a vehicle of scenario {scenario.name} (ids {scenario.vehicle_ids})"
        )
    if args.tick_timeout <= 0:
        raise UserError("--tick-timeout must be positive")
    vehicle = (
        parse_udp(args.vehicle, "--vehicle")
        if args.vehicle
        else ("127.0.0.1", args.port_base + args.sysid)
    )
    return AgentConfig(
        sysid=args.sysid, scenario=scenario, vehicle=vehicle, zenoh=options_from_args(args),
        tick_timeout_s=args.tick_timeout, realtime=args.clock == "realtime",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    config = _config_from_args(args)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(
        level=level, format=f"agent[{config.sysid}] %(levelname)s %(message)s", stream=sys.stderr
    )
    stop = threading.Event()
    install_stop_signals(stop)
    return run_agent(config, stop)
