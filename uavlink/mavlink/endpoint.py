"""Sans-IO MAVLink 2 endpoint of a SITL vehicle (docs/vehicle.md): bytes and time in, events and
frames out, over pymavlink's codec (:mod:`uavlink.mavlink.wire`).

The endpoint owns the protocol side of the vehicle: arming and mode state
(:mod:`uavlink.mavlink.states`), stream scheduling, setpoint intake
(:mod:`uavlink.mavlink.setpoints`), signing and counters of bad input; it dispatches
commands (:mod:`uavlink.mavlink.commands`) and the parameter, mission, TIMESYNC and PING
protocols (:mod:`uavlink.mavlink.services`) to tables of handlers over the few members of
the endpoint they use. It never touches a socket or a clock. The caller
(``vehicles/vehicle.py``)

- feeds every received datagram to :meth:`VehicleEndpoint.receive` with the simulation
  time, and sends what :meth:`VehicleEndpoint.data_to_send` returns (replies);
- calls :meth:`VehicleEndpoint.tick` once per control tick with a
  :class:`~uavlink.mavlink.telemetry.Telemetry` snapshot and sends the frames it returns
  (streams, failsafe, queued parameters);
- applies the events of :meth:`VehicleEndpoint.next_events`
  (:mod:`uavlink.mavlink.events`: setpoints, mode and arming changes, settings changes) to
  its simulation.

Errors come in two families: the caller's misuse raises; a peer's bad bytes
never do — they are counted in :class:`~uavlink.mavlink.events.Counters`, reported in
SYS_STATUS and warned about at most once per :data:`WARNING_INTERVAL_S` per kind.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from uavlink.core.geodesy import Home
from uavlink.mavlink import commands, missions, services
from uavlink.mavlink.auto import MissionRunner, mission_current_message
from uavlink.mavlink.events import (
    AccelerationSetpoint,
    ArmingChanged,
    AttitudeSetpoint,
    Counters,
    Event,
    GuidanceChanged,
    ModeChanged,
    Problem,
    SettingsChanged,
    VelocitySetpoint,
)
from uavlink.mavlink.params import (
    DEFAULT_STREAM_RATES_HZ,
    STREAM_PARAM_IDS,
    VehicleSettings,
    get_param,
    set_param,
)
from uavlink.mavlink.setpoints import acceleration_setpoint, attitude_setpoint, bad_fields
from uavlink.mavlink.states import (
    ARMING_TABLE,
    CUSTOM_MODE,
    MODE_TABLE,
    ArmEvent,
    ArmState,
    Mode,
    ModeEvent,
    ParamState,
    mode_event_for_request,
    mode_from_custom_mode,
)
from uavlink.mavlink.streams import STREAMS_BY_ID, STREAMS_BY_NAME, Stream
from uavlink.mavlink.telemetry import (
    Args,
    Telemetry,
    autopilot_version_message,
    heartbeat_message,
    sys_status_message,
)
from uavlink.mavlink.wire import (
    MAX_DATAGRAM_BYTES,
    new_codec,
    pack_args,
    pack_next,
    parse_datagram,
    signing_timestamp,
)

__all__ = ["WARNING_INTERVAL_S", "EndpointConfig", "VehicleEndpoint"]

_log = logging.getLogger("uavlink.mavlink")

WARNING_INTERVAL_S = 5.0  # at most one STATUSTEXT/log line per kind of problem per interval


@dataclass(frozen=True, slots=True)
class EndpointConfig:
    """Identity and security of an endpoint. ``unix_epoch_s`` is the Unix time of simulation
    time 0 (SYSTEM_TIME, signing timestamps); pass a constant for reproducible frames."""

    sysid: int
    compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    signing_key: bytes | None = None
    signing_link_id: int = 0
    unix_epoch_s: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be within 1..255, got {self.sysid}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing key must be 32 bytes")


class VehicleEndpoint:
    """The MAVLink side of one vehicle. Not thread-safe; one caller drives it.

    It implements :class:`~uavlink.mavlink.commands.CommandTarget` and
    :class:`~uavlink.mavlink.services.ServiceTarget` for its handler tables.
    """

    def __init__(
        self,
        config: EndpointConfig,
        settings: VehicleSettings,
        *,
        mode: Mode = Mode.CRUISE,
        armed: bool = True,
        t_s: float = 0.0,
    ) -> None:
        self.config = config
        self.settings = settings
        self.mode = mode
        self.arm_state = ArmState.ARMED if armed else ArmState.DISARMED
        self.param_transfer = services.ParamTransfer()
        self.missions = missions.MissionProtocol()
        self._runner = MissionRunner()
        self._mission_reported: tuple[int, int] | None = None  # (current, count) last sent
        self.counters = Counters()
        self._codec = new_codec(
            config.sysid,
            config.compid,
            signing_key=config.signing_key,
            signing_link_id=config.signing_link_id,
            signing_unix_s=config.unix_epoch_s + t_s,
        )
        self._out: list[bytes] = []
        self._events: list[Event] = []
        self._next_due: dict[str, float] = dict.fromkeys(DEFAULT_STREAM_RATES_HZ, t_s)
        self._soonest_due = t_s  # the earliest of them (a tick before it sends no stream)
        # the streams on: (the rates they are of, [(stream, interval s)] in the table's order)
        self._streamed: tuple[dict[str, float] | None, list[tuple[Stream, float]]] = (None, [])
        # A vehicle started in OFFBOARD (a swarm run) holds its start state as the setpoint:
        # its agent has one setpoint timeout, from the start, to send the first one.
        self._last_setpoint_s: float | None = t_s if mode is Mode.OFFBOARD else None
        self._warned_at: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._telemetry: Telemetry | None = None
        self._battery_failsafe_done = False  # the low-battery failsafe acts once
        self._now = t_s
        tables = (commands.MESSAGES, services.MESSAGES, missions.MESSAGES)
        self._handlers: dict[str, Callable[[mavlink.MAVLink_message], None]] = {
            name: functools.partial(handler, self)
            for table in tables
            for name, handler in table.items()
        }
        self._handlers["SET_ATTITUDE_TARGET"] = self._on_set_attitude_target
        self._handlers["SET_POSITION_TARGET_LOCAL_NED"] = self._on_set_position_target
        self._handlers["SET_POSITION_TARGET_GLOBAL_INT"] = self._on_set_position_target
        self._handlers["SET_MODE"] = self._on_set_mode

    # --- public API ------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.arm_state is ArmState.ARMED

    @property
    def custom_mode(self) -> int:
        return CUSTOM_MODE[self.mode]

    @property
    def param_state(self) -> ParamState:
        """Whether a PARAM_REQUEST_LIST is still being sent."""
        return self.param_transfer.state

    @property
    def now(self) -> float:
        """Simulation time of the last :meth:`receive` or :meth:`tick`."""
        return self._now

    @property
    def telemetry(self) -> Telemetry | None:
        """The snapshot of the last :meth:`tick` (``None`` before the first)."""
        return self._telemetry

    @property
    def unix_epoch_s(self) -> float:
        return self.config.unix_epoch_s

    @property
    def home(self) -> Home:
        """The model frame's origin on the earth (HOME_* parameters)."""
        s = self.settings
        return Home(s.home_lat_deg, s.home_lon_deg, s.home_alt_m)

    def receive(self, data: bytes, t_s: float) -> int:
        """Parse one datagram received at simulation time ``t_s``; return how many frames in
        it were accepted (a caller may treat the sender as a peer only if > 0)."""
        rejected_before = self.counters.rejected
        accepted = self._receive(data, t_s)
        if self.counters.rejected > rejected_before:
            self.counters.datagrams_rejected += 1
        return accepted

    def _receive(self, data: bytes, t_s: float) -> int:
        self._now = t_s
        self.counters.datagrams += 1
        if len(data) > MAX_DATAGRAM_BYTES:
            self.counters.oversized += 1
            self.warn("oversized", f"dropped a {len(data)}-byte datagram")
            return 0
        try:
            messages, truncated = parse_datagram(self._codec, data)
        except Exception as exc:  # the codec should not raise in robust mode; survive anyway
            self.counters.bad_frames += 1
            self.warn("bad_frame", f"undecodable datagram ({exc})")
            return 0
        if truncated:
            self.counters.truncated += 1
            self.warn("truncated", f"datagram ends in a truncated frame ({truncated} bytes)")
        return sum(self._dispatch(msg) for msg in messages)

    def tick(self, t_s: float, telemetry: Telemetry, *, unix_s: float | None = None) -> list[bytes]:
        """Advance protocol time to ``t_s``: failsafe, due streams, queued parameters.

        ``unix_s``: the wall clock's Unix time now, which signing timestamps follow (they
        never go back); without it, ``unix_epoch_s + t_s`` (reproducible frames). A vehicle
        flying faster or slower than the wall clock passes it: the one-minute window in
        which a peer takes a new signed stream is wall time."""
        self._now = t_s
        self._telemetry = telemetry
        if self.config.signing_key is not None:
            sig = self._codec.signing
            now = self.config.unix_epoch_s + t_s if unix_s is None else unix_s
            sig.timestamp = max(sig.timestamp, signing_timestamp(now))
        self._check_setpoint_timeout(t_s)
        self._check_battery(telemetry)
        self.missions.tick(self)
        if self.mode is Mode.AUTO:
            self._fly_mission(t_s, telemetry)
        if t_s + 1e-9 >= self._soonest_due:
            self._send_streams(t_s, telemetry)
        services.drain_params(self)
        return self.data_to_send()

    def _send_streams(self, t_s: float, telemetry: Telemetry) -> None:
        """The streams due at ``t_s``, in the table's order, each then due again one
        interval on (or an interval from now, if it fell behind)."""
        rates = self.settings.stream_rates_hz
        if self._streamed[0] is not rates:  # (the streams on, once per change of rates)
            on = [(STREAMS_BY_NAME[name], 1.0 / rate) for name, rate in rates.items() if rate > 0]
            self._streamed = (rates, on)
        next_due, epoch = self._next_due, self.config.unix_epoch_s
        soonest = math.inf
        for stream, interval in self._streamed[1]:
            name = stream.name
            due = next_due[name]
            if t_s + 1e-9 >= due:
                due += interval
                due = next_due[name] = due if due > t_s else t_s + interval
                if stream.args is not None and stream.cls is not None:  # (from its values)
                    self._send_packed(stream.cls, stream.args(telemetry, epoch))
                else:
                    msg = stream.build(self)
                    if msg is not None:
                        self.send_message(msg)
            soonest = min(soonest, due)
        self._soonest_due = soonest

    def data_to_send(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def next_events(self) -> list[Event]:
        events, self._events = self._events, []
        return events

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (cut to 50 characters)."""
        self.send_message(
            mavlink.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"))
        )

    # --- sending ---------------------------------------------------------------------

    def send_message(self, msg: mavlink.MAVLink_message) -> None:
        """Queue ``msg`` for :meth:`data_to_send`, packed with the next sequence number."""
        try:
            frame = pack_next(self._codec, msg)
        except Exception as exc:  # a value out of its wire type: a bug, never fatal
            self._not_packed(msg.get_type(), exc)
            return
        self._out.append(frame)

    def _send_packed(self, cls: type[mavlink.MAVLink_message], args: Args) -> None:
        """:meth:`send_message` of ``cls(*args)``, packed without making the message."""
        try:
            frame = pack_args(self._codec, cls, args)
        except Exception as exc:
            self._not_packed(cls.msgname, exc)
            return
        self._out.append(frame)

    def _not_packed(self, name: str, exc: Exception) -> None:
        self.counters.internal_errors += 1
        _log.error("could not pack %s: %s", name, exc)

    def heartbeat(self) -> mavlink.MAVLink_message:
        return heartbeat_message(self.mode, self.armed)

    def autopilot_version(self) -> mavlink.MAVLink_message:
        return autopilot_version_message(self.config.sysid)

    def sys_status(self) -> mavlink.MAVLink_message:
        c = self.counters
        tel = self._telemetry
        return sys_status_message(
            c.errors,
            c.drop_rate_cpct(),
            (c.bad_signature, c.bad_fields, c.wrong_target, c.setpoint_timeouts),
            None if tel is None else tel.battery,
        )

    def message_for(self, name: str) -> mavlink.MAVLink_message | None:
        """The current instance of a streamed message (for REQUEST_MESSAGE), if any."""
        stream = STREAMS_BY_NAME.get(name)
        return None if stream is None else stream.build(self)

    def mission_current(self) -> mavlink.MAVLink_message:
        return mission_current_message(self.missions, self.mode is Mode.AUTO)

    def mission_changed(self, mission_type: int) -> None:
        """A list was uploaded or cleared, or the current item set: AUTO flies it afresh."""
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self._runner.reset()
            self.send_message(self.mission_current())

    def _fly_mission(self, t_s: float, tel: Telemetry) -> None:
        step = self._runner.step(self.missions, t_s, tel.state, self.home, self.settings)
        self._events.extend(step.guidance)
        for seq in step.reached:
            self.send_message(mavlink.MAVLink_mission_item_reached_message(seq))
        if step.current != self.missions.current:  # (past the last item once complete)
            self.missions.current = step.current
            self.send_message(self.mission_current())
        if step.complete:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "mission complete")
        if step.mode is not None:
            self.request_mode(step.mode, "mission")

    def guide(self, event: GuidanceChanged) -> None:
        """Hand a guided command's new references to the simulation."""
        self._events.append(event)

    def refuse(self, text: str) -> int:
        """A command refused: say why (STATUSTEXT WARNING, not rate-limited: one per
        command) and return MAV_RESULT_DENIED for its ACK."""
        _log.info("sysid %d: %s", self.config.sysid, text)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, text)
        return mavlink.MAV_RESULT_DENIED

    # --- problems --------------------------------------------------------------------

    def warn(self, kind: str, text: str) -> None:
        """STATUSTEXT + log line, at most once per WARNING_INTERVAL_S per kind."""
        last = self._warned_at.get(kind)
        if last is not None and self._now - last < WARNING_INTERVAL_S:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return
        more = self._suppressed.pop(kind, 0)
        self._warned_at[kind] = self._now
        suffix = f" (+{more} more)" if more else ""
        _log.warning("sysid %d: %s%s", self.config.sysid, text, suffix)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{text}{suffix}")

    def note(self, problem: Problem) -> None:
        """Count a problem with a peer's input and warn about it."""
        self.counters.count(problem.counter)
        self.warn(problem.kind, problem.text)

    # --- dispatch --------------------------------------------------------------------

    def _dispatch(self, msg: mavlink.MAVLink_message) -> int:
        name = msg.get_type()
        if name == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                self.counters.bad_signature += 1
                self.warn("bad_signature", "rejected unsigned or badly signed frame")
            else:
                self.counters.bad_frames += 1
                self.warn("bad_frame", f"bad frame: {reason[:40]}")
            return 0
        if name == "UNKNOWN" or name.startswith("UNKNOWN_"):
            self.counters.unknown_messages += 1
            return 0
        self.counters.frames += 1
        handler = self._handlers.get(name)
        if handler is not None:
            try:
                handler(msg)
            except Exception:  # a bug must not take the vehicle down
                self.counters.internal_errors += 1
                _log.exception("sysid %d: handler for %s failed", self.config.sysid, name)
        return 1

    def for_us(self, msg: mavlink.MAVLink_message, *, component: bool = True) -> bool:
        """Addressed to this system (and component)? Count and drop the ones that are not."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0) if component else 0
        if target_system in (0, self.config.sysid) and target_component in (0, self.config.compid):
            return True
        self.counters.wrong_target += 1
        self.warn(
            "wrong_target", f"ignored {msg.get_type()} for {target_system}/{target_component}"
        )
        return False

    # --- setpoints (validated in uavlink.mavlink.setpoints) ----------------------------

    def _on_set_attitude_target(self, msg: mavlink.MAVLink_message) -> None:
        if self.for_us(msg):
            self._take_setpoint(*attitude_setpoint(msg, self._now))

    def _on_set_position_target(self, msg: mavlink.MAVLink_message) -> None:
        if self.for_us(msg):
            self._take_setpoint(*acceleration_setpoint(msg, self._now))

    def _take_setpoint(
        self,
        event: AttitudeSetpoint | AccelerationSetpoint | VelocitySetpoint | None,
        problem: Problem | None,
    ) -> None:
        if problem is not None:
            self.note(problem)
        if event is not None:
            self._last_setpoint_s = self._now
            self._events.append(event)

    def setpoint_fresh(self, t_s: float) -> bool:
        last = self._last_setpoint_s
        return last is not None and t_s - last <= self.settings.setpoint_timeout_s

    def _check_setpoint_timeout(self, t_s: float) -> None:
        if self.mode is Mode.OFFBOARD and not self.setpoint_fresh(t_s):
            self.counters.setpoint_timeouts += 1
            self._apply_mode_event(ModeEvent.SETPOINT_TIMEOUT, "setpoint timeout")
            self.warn(
                "setpoint_timeout",
                f"no setpoint for {self.settings.setpoint_timeout_s:g} s: CRUISE",
            )

    def _check_battery(self, telemetry: Telemetry) -> None:
        """The low-battery failsafe: once, at BATT_LOW_PCT left, BATT_FS_ACT's mode."""
        s = self.settings
        action = int(s.battery_failsafe)
        if self._battery_failsafe_done or action == 0:
            return
        if 100.0 * telemetry.battery.remaining > s.battery_low_pct:
            return
        self._battery_failsafe_done = True
        event = ModeEvent.BATTERY_LOW_RTL if action == 2 else ModeEvent.BATTERY_LOW_CRUISE
        self.statustext(
            mavlink.MAV_SEVERITY_CRITICAL,
            f"battery {100.0 * telemetry.battery.remaining:.0f}%: failsafe",
        )
        self._apply_mode_event(event, "battery low")

    # --- modes and arming (tables in uavlink.mavlink.states) ---------------------------

    def request_mode(self, requested: Mode | None, reason: str) -> int:
        """Apply a mode request; return the MAV_RESULT for its ACK."""
        has_mission = bool(self.missions.mission)
        event = mode_event_for_request(requested, self.setpoint_fresh(self._now), has_mission)
        result = self._apply_mode_event(event, reason)
        if event is ModeEvent.REQUEST_OFFBOARD_STALE and result != mavlink.MAV_RESULT_ACCEPTED:
            self.warn("mode_denied", "OFFBOARD needs a setpoint first")
        if event is ModeEvent.REQUEST_AUTO_EMPTY:
            self.warn("mode_denied", "AUTO needs a mission first")
        return mavlink.MAV_RESULT_DENIED if result is None else result

    def _apply_mode_event(self, event: ModeEvent, reason: str) -> int | None:
        new_mode, result = MODE_TABLE[(self.mode, event)]
        if new_mode is not self.mode:
            _log.info(
                "sysid %d: mode %s -> %s (%s)",
                self.config.sysid,
                self.mode.value,
                new_mode.value,
                reason,
            )
            self.mode = new_mode
            if new_mode is Mode.AUTO:
                self._runner.reset()
            self._events.append(ModeChanged(self._now, new_mode, reason))
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"mode {new_mode.value} ({reason})")
        return result

    def request_arming(self, event: ArmEvent) -> int:
        """Apply an arming request; return the MAV_RESULT for its ACK."""
        new_state, result = ARMING_TABLE[(self.arm_state, event)]
        if new_state is not self.arm_state:
            self.arm_state = new_state
            _log.info("sysid %d: %s", self.config.sysid, new_state.value.lower())
            self._events.append(ArmingChanged(self._now, self.armed))
            self.statustext(mavlink.MAV_SEVERITY_INFO, new_state.value.lower())
        return result

    def _on_set_mode(self, msg: mavlink.MAVLink_message) -> None:
        if (
            self.for_us(msg, component=False)
            and msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            self.request_mode(mode_from_custom_mode(float(msg.custom_mode)), "SET_MODE")

    # --- streams and settings ----------------------------------------------------------

    def set_stream_interval(self, message_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: −1 off, 0 default, > 0 interval in µs."""
        stream = STREAMS_BY_ID.get(message_id)
        if stream is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        name = stream.name
        if not math.isfinite(interval_us):
            self.note(bad_fields("non-finite message interval"))
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            rate = 0.0
        elif interval_us == 0:
            rate = DEFAULT_STREAM_RATES_HZ[name]
        else:
            rate = min(1e6 / interval_us, 1000.0)
        self.change_setting(STREAM_PARAM_IDS[name], rate)
        return mavlink.MAV_RESULT_ACCEPTED

    def stream_interval_us(self, message_id: int) -> int:
        stream = STREAMS_BY_ID.get(message_id)
        if stream is None:
            return 0
        rate = self.settings.stream_rates_hz.get(stream.name, 0.0)
        return round(1e6 / rate) if rate > 0 else -1

    def message_name(self, message_id: int) -> str | None:
        """Name of a streamed message by id (``None`` if it is not one)."""
        stream = STREAMS_BY_ID.get(message_id)
        return None if stream is None else stream.name

    def change_setting(self, pid: str, value: float) -> None:
        """Set parameter ``pid`` (:class:`~uavlink.mavlink.params.ParamRejectedError` if
        invalid); a changed stream rate is due at once; the caller hears SettingsChanged."""
        settings = set_param(self.settings, pid, value)
        if settings == self.settings:
            return
        old_rates = self.settings.stream_rates_hz
        self.settings = settings
        for name, rate in settings.stream_rates_hz.items():
            if rate != old_rates.get(name):
                self._next_due[name] = self._soonest_due = self._now
        self._events.append(SettingsChanged(self._now, pid, settings))
        _log.info("sysid %d: %s = %g", self.config.sysid, pid, get_param(settings, pid))
