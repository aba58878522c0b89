"""Sans-IO MAVLink 2 endpoint of a SITL vehicle (docs/vehicle.md): bytes and time in, events and
frames out, over pymavlink's codec (``MAVLink(file=None)``, ``parse_buffer``, ``pack``).

The endpoint owns the protocol side of the vehicle: arming and mode state, parameters
(:mod:`uavlink.mavlink.params`), stream scheduling, command/ACK, the empty mission,
TIMESYNC, STATUSTEXT warnings, signing, and counters of bad input. It never touches a
socket or a clock. The caller (``uavlink/vehicles/vehicle.py``)

- feeds every received datagram to :meth:`VehicleEndpoint.receive` with the simulation
  time, and sends what :meth:`VehicleEndpoint.data_to_send` returns (replies);
- calls :meth:`VehicleEndpoint.tick` once per control tick with a
  :class:`~uavlink.mavlink_telemetry.Telemetry` snapshot and sends the frames it returns
  (streams, failsafe, queued parameters);
- applies the events of :meth:`VehicleEndpoint.next_events` (setpoints, mode and arming
  changes, settings changes) to its simulation.

Errors come in two families: the caller's misuse raises; a peer's bad bytes
never do — they are counted in :class:`Counters`, reported in SYS_STATUS and warned about
at most once per :data:`WARNING_INTERVAL_S` per kind.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from uavlink import __version__
from uavlink.mavlink.commands import handle_command
from uavlink.mavlink.params import (
    DEFAULT_STREAM_RATES_HZ,
    PARAM_IDS,
    STREAM_PARAM_IDS,
    ParamRejectedError,
    VehicleSettings,
    get_param,
    param_index,
    set_param,
)
from uavlink.mavlink.states import (
    ARMING_TABLE,
    CUSTOM_MODE,
    MISSION_TABLE,
    MODE_TABLE,
    PARAM_TABLE,
    ArmEvent,
    ArmState,
    MissionEvent,
    MissionReply,
    Mode,
    ModeEvent,
    ParamEvent,
    ParamState,
    mode_event_for_request,
    mode_from_custom_mode,
)
from uavlink.mavlink.telemetry import Telemetry, build_message, sys_status_message

__all__ = [
    "ACCEL_MAX_MPS2",
    "MAX_DATAGRAM_BYTES",
    "QUATERNION_NORM_TOLERANCE",
    "AccelerationSetpoint",
    "ArmingChanged",
    "AttitudeSetpoint",
    "Counters",
    "EndpointConfig",
    "Event",
    "ModeChanged",
    "SettingsChanged",
    "VehicleEndpoint",
    "frame_source",
    "reset_parser",
    "signing_timestamp",
]

_log = logging.getLogger("uavlink.mavlink")

MAX_DATAGRAM_BYTES = 2048  # larger datagrams are dropped unparsed (a MAVLink 2 frame is ≤ 280 B)
QUATERNION_NORM_TOLERANCE = 0.1  # |‖q‖ − 1| above this: rejected; below: normalised
ACCEL_MAX_MPS2 = 100.0  # acceleration setpoints are scaled down to this norm
WARNING_INTERVAL_S = 5.0  # at most one STATUSTEXT/log line per kind of problem per interval
PARAM_VALUES_PER_TICK = 20
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, the MAVLink 2 signing epoch


def frame_source(frame: bytes) -> tuple[int, int] | None:
    """(system, component) from a MAVLink 2 or 1 frame's header; None if it has none."""
    if len(frame) >= 7 and frame[0] == 0xFD:
        return frame[5], frame[6]
    if len(frame) >= 5 and frame[0] == 0xFE:
        return frame[3], frame[4]
    return None


_MSG_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_STREAM_RATES_HZ}
_MSG_NAMES = {v: k for k, v in _MSG_IDS.items()}
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
_ATT_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_POS_VEL_IGNORE = 0b111111
_ACCEL_BITS = 0b1111000000  # AX, AY, AZ ignore bits and FORCE_SET: all must be clear


def reset_parser(codec: mavlink.MAVLink) -> None:
    """Put pymavlink's parser back to its start state, keeping the rest of the codec.

    The endpoint keeps one codec for its life (its signing state, the per-stream
    timestamps that reject replayed frames, must persist) but parses each datagram on its
    own. pymavlink has no public reset, so this sets the parser fields its
    ``MAVLink.__init__`` sets; pyproject.toml bounds pymavlink to the releases a test
    (tests/test_dependency_pins.py) checks this against.
    """
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = mavlink.HEADER_LEN_V1 + 2
    codec.have_prefix_error = False


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (10 µs units since 2015-01-01) of a Unix time."""
    return max(int((unix_s - _SIGNING_EPOCH_UNIX_S) * 100_000), 0)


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


# --- events for the caller --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """A valid SET_ATTITUDE_TARGET: unit body quaternion ``q`` (w, x, y, z), thrust in [0, 1]
    (``None`` when the client set the throttle-ignore bit: keep the last thrust)."""

    t_s: float
    q: tuple[float, float, float, float]
    thrust: float | None
    stamp_ms: int | None = None  # the message's time_boot_ms (lockstep matches it to ticks)


@dataclass(frozen=True, slots=True)
class AccelerationSetpoint:
    """A valid acceleration-only SET_POSITION_TARGET_LOCAL_NED, as ``u`` ``(3,)`` in the model
    frame (x north, y east, z up; m/s²) — the ``u`` of Eq. 7 for Eqs. 8–10."""

    t_s: float
    u: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ModeChanged:
    t_s: float
    mode: Mode
    reason: str


@dataclass(frozen=True, slots=True)
class ArmingChanged:
    t_s: float
    armed: bool


@dataclass(frozen=True, slots=True)
class SettingsChanged:
    t_s: float
    param_id: str
    settings: VehicleSettings


Event = AttitudeSetpoint | AccelerationSetpoint | ModeChanged | ArmingChanged | SettingsChanged


@dataclass
class Counters:
    """Input statistics. ``errors`` is what SYS_STATUS reports as ``errors_comm``."""

    datagrams: int = 0
    datagrams_rejected: int = 0  # datagrams in which at least one thing was rejected
    frames: int = 0  # frames decoded and accepted
    bad_frames: int = 0  # bad CRC, bad length, bad prefix, bad header
    truncated: int = 0  # datagrams ending in an incomplete frame
    oversized: int = 0  # datagrams above MAX_DATAGRAM_BYTES, dropped unparsed
    bad_signature: int = 0  # unsigned or wrongly signed while signing is on
    bad_fields: int = 0  # NaN/Inf, non-unit quaternion, out-of-range values: message dropped
    clamped: int = 0  # out-of-range values clamped (message kept)
    wrong_target: int = 0  # addressed to another system or component
    unsupported: int = 0  # setpoint type masks / frames we do not fly
    unknown_messages: int = 0  # message ids outside the dialect (not an error)
    setpoint_timeouts: int = 0
    internal_errors: int = 0  # a handler raised: a bug, survived and logged

    @property
    def errors(self) -> int:
        return (
            self.bad_frames
            + self.truncated
            + self.oversized
            + self.bad_signature
            + self.bad_fields
            + self.clamped
            + self.wrong_target
            + self.unsupported
        )

    @property
    def rejected(self) -> int:
        return self.errors - self.clamped

    def drop_rate_cpct(self) -> int:
        """Datagrams with something rejected, per datagram received, in c% (SYS_STATUS
        ``drop_rate_comm``)."""
        return (10000 * self.datagrams_rejected) // self.datagrams if self.datagrams else 0


class VehicleEndpoint:
    """The MAVLink side of one vehicle. Not thread-safe; one caller drives it."""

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
        self.param_state = ParamState.IDLE
        self.counters = Counters()
        self._codec = mavlink.MAVLink(None, config.sysid, config.compid)
        self._codec.robust_parsing = True
        if config.signing_key is not None:
            sig = self._codec.signing
            sig.secret_key = config.signing_key
            sig.link_id = config.signing_link_id
            sig.sign_outgoing = True
            sig.allow_unsigned_callback = None  # unsigned input is rejected
            sig.timestamp = signing_timestamp(config.unix_epoch_s + t_s)
        self._out: list[bytes] = []
        self._events: list[Event] = []
        self._next_due: dict[str, float] = dict.fromkeys(DEFAULT_STREAM_RATES_HZ, t_s)
        self._param_queue: list[int] = []
        # A vehicle started in OFFBOARD (a swarm run) holds its start state as the setpoint:
        # its agent has one setpoint timeout, from the start, to send the first one.
        self._last_setpoint_s: float | None = t_s if mode is Mode.OFFBOARD else None
        self._warned_at: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._telemetry: Telemetry | None = None
        self._now = t_s
        self._handlers: dict[str, Callable[[mavlink.MAVLink_message], None]] = {
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission,
            "MISSION_COUNT": self._on_mission,
            "MISSION_CLEAR_ALL": self._on_mission,
            "MISSION_REQUEST_INT": self._on_mission,
            "MISSION_REQUEST": self._on_mission,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
        }

    # --- public API ------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.arm_state is ArmState.ARMED

    @property
    def custom_mode(self) -> int:
        return CUSTOM_MODE[self.mode]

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
            self._warn("oversized", f"dropped a {len(data)}-byte datagram")
            return 0
        codec = self._codec
        # Each datagram is parsed on its own: a truncated frame never eats the next datagram.
        reset_parser(codec)
        try:
            messages = codec.parse_buffer(data) or []
        except Exception as exc:  # the codec should not raise in robust mode; survive anyway
            self.counters.bad_frames += 1
            self._warn("bad_frame", f"undecodable datagram ({exc})")
            return 0
        if codec.buf_len() > 0:
            self.counters.truncated += 1
            self._warn("truncated", f"datagram ends in a truncated frame ({codec.buf_len()} bytes)")
        accepted = 0
        for msg in messages:
            accepted += self._dispatch(msg)
        return accepted

    def tick(self, t_s: float, telemetry: Telemetry) -> list[bytes]:
        """Advance protocol time to ``t_s``: failsafe, due streams, queued parameters."""
        self._now = t_s
        self._telemetry = telemetry
        if self.config.signing_key is not None:
            sig = self._codec.signing
            sig.timestamp = max(sig.timestamp, signing_timestamp(self.config.unix_epoch_s + t_s))
        self._check_setpoint_timeout(t_s)
        for name, rate in self.settings.stream_rates_hz.items():
            if rate <= 0.0 or t_s + 1e-9 < self._next_due[name]:
                continue
            interval = 1.0 / rate
            due = self._next_due[name] + interval
            self._next_due[name] = due if due > t_s else t_s + interval
            self._emit_stream(name, telemetry)
        self._drain_params()
        return self.data_to_send()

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
        try:
            frame = msg.pack(self._codec)
        except Exception as exc:  # a value out of its wire type: a bug, never fatal
            self.counters.internal_errors += 1
            _log.error("could not pack %s: %s", msg.get_type(), exc)
            return
        self._codec.seq = (self._codec.seq + 1) % 256
        self._out.append(frame)

    def heartbeat(self) -> mavlink.MAVLink_message:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode is Mode.OFFBOARD:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING,
            mavlink.MAV_AUTOPILOT_GENERIC,
            base,
            self.custom_mode,
            status,
            3,
        )

    def autopilot_version(self) -> mavlink.MAVLink_message:
        major, minor, patch = (int(p) for p in [*__version__.split("."), "0", "0"][:3])
        version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.config.sysid
        )

    def message_for(self, name: str) -> mavlink.MAVLink_message | None:
        """The current instance of a streamable message (for REQUEST_MESSAGE), if any."""
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "SYS_STATUS":
            c = self.counters
            return sys_status_message(
                c.errors,
                c.drop_rate_cpct(),
                (c.bad_signature, c.bad_fields, c.wrong_target, c.setpoint_timeouts),
            )
        if self._telemetry is None:
            return None
        return build_message(name, self._telemetry, self.config.unix_epoch_s)

    def _emit_stream(self, name: str, telemetry: Telemetry) -> None:
        msg = self.message_for(name)
        if msg is not None:
            self.send_message(msg)

    # --- problems --------------------------------------------------------------------

    def _warn(self, kind: str, text: str) -> None:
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

    def _reject_fields(self, what: str) -> None:
        self.counters.bad_fields += 1
        self._warn("bad_fields", f"rejected {what}")

    # --- dispatch --------------------------------------------------------------------

    def _dispatch(self, msg: mavlink.MAVLink_message) -> int:
        name = msg.get_type()
        if name == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                self.counters.bad_signature += 1
                self._warn("bad_signature", "rejected unsigned or badly signed frame")
            else:
                self.counters.bad_frames += 1
                self._warn("bad_frame", f"bad frame: {reason[:40]}")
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

    def _for_us(self, msg: mavlink.MAVLink_message, *, component: bool = True) -> bool:
        """Addressed to this system (and component)? Count and drop the ones that are not."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0) if component else 0
        if target_system in (0, self.config.sysid) and target_component in (0, self.config.compid):
            return True
        self.counters.wrong_target += 1
        self._warn(
            "wrong_target", f"ignored {msg.get_type()} for {target_system}/{target_component}"
        )
        return False

    # --- setpoints -------------------------------------------------------------------

    def _on_set_attitude_target(self, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        if msg.type_mask & _ATT_IGNORE:
            self.counters.unsupported += 1
            self._warn("unsupported_setpoint", "rate-only attitude targets are not flown")
            return
        w, x, y, z = (float(c) for c in msg.q)  # plain floats: this runs at setpoint rate
        if not all(map(math.isfinite, (w, x, y, z))):
            self._reject_fields("non-finite attitude quaternion")
            return
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            self._reject_fields(f"attitude quaternion of norm {norm:.3g}")
            return
        thrust: float | None = None
        if not msg.type_mask & _THROTTLE_IGNORE:
            thrust = float(msg.thrust)
            if not math.isfinite(thrust):
                self._reject_fields("non-finite thrust")
                return
            if not 0.0 <= thrust <= 1.0:
                self.counters.clamped += 1
                self._warn("clamped", f"thrust {thrust:.3g} clamped to [0, 1]")
                thrust = min(max(thrust, 0.0), 1.0)
        self._last_setpoint_s = self._now
        self._events.append(
            AttitudeSetpoint(
                self._now, (w / norm, x / norm, y / norm, z / norm), thrust, int(msg.time_boot_ms)
            )
        )

    def _on_set_position_target(self, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        mask = msg.type_mask
        frame_ok = msg.coordinate_frame in (
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
        )
        if not frame_ok or (mask & _POS_VEL_IGNORE) != _POS_VEL_IGNORE or mask & _ACCEL_BITS:
            self.counters.unsupported += 1
            self._warn("unsupported_setpoint", "only acceleration-only LOCAL_NED targets are flown")
            return
        north, east, down = float(msg.afx), float(msg.afy), float(msg.afz)
        if not all(map(math.isfinite, (north, east, down))):
            self._reject_fields("non-finite acceleration")
            return
        norm = math.sqrt(north * north + east * east + down * down)
        if norm > ACCEL_MAX_MPS2:
            self.counters.clamped += 1
            self._warn("clamped", f"acceleration {norm:.3g} m/s2 scaled down")
            k = ACCEL_MAX_MPS2 / norm
            north, east, down = k * north, k * east, k * down
        self._last_setpoint_s = self._now
        self._events.append(AccelerationSetpoint(self._now, (north, east, -down)))

    def setpoint_fresh(self, t_s: float) -> bool:
        last = self._last_setpoint_s
        return last is not None and t_s - last <= self.settings.setpoint_timeout_s

    def _check_setpoint_timeout(self, t_s: float) -> None:
        if self.mode is Mode.OFFBOARD and not self.setpoint_fresh(t_s):
            self.counters.setpoint_timeouts += 1
            self._apply_mode_event(ModeEvent.SETPOINT_TIMEOUT, "setpoint timeout")
            self._warn(
                "setpoint_timeout",
                f"no setpoint for {self.settings.setpoint_timeout_s:g} s: CRUISE",
            )

    # --- modes and arming (tables in uavlink.mavlink_states) ---------------------------

    def request_mode(self, requested: Mode | None, reason: str) -> int:
        """Apply a mode request; return the MAV_RESULT for its ACK."""
        event = mode_event_for_request(requested, self.setpoint_fresh(self._now))
        result = self._apply_mode_event(event, reason)
        if event is ModeEvent.REQUEST_OFFBOARD_STALE and result != mavlink.MAV_RESULT_ACCEPTED:
            self._warn("mode_denied", "OFFBOARD needs a setpoint first")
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
            self._events.append(ModeChanged(self._now, new_mode, reason))
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"mode {new_mode.value} ({reason})")
        return result

    def request_arming(self, event: ArmEvent) -> int:
        new_state, result = ARMING_TABLE[(self.arm_state, event)]
        if new_state is not self.arm_state:
            self.arm_state = new_state
            _log.info("sysid %d: %s", self.config.sysid, new_state.value.lower())
            self._events.append(ArmingChanged(self._now, self.armed))
            self.statustext(mavlink.MAV_SEVERITY_INFO, new_state.value.lower())
        return result

    def _on_set_mode(self, msg: mavlink.MAVLink_message) -> None:
        if (
            self._for_us(msg, component=False)
            and msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            self.request_mode(mode_from_custom_mode(float(msg.custom_mode)), "SET_MODE")

    # --- commands (uavlink.mavlink_commands) -------------------------------------------

    def _on_command_long(self, msg: mavlink.MAVLink_message) -> None:
        if self._for_us(msg):
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            handle_command(self, msg, msg.command, params)

    def _on_command_int(self, msg: mavlink.MAVLink_message) -> None:
        if self._for_us(msg):
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                float(msg.x),
                float(msg.y),
                msg.z,
            )
            handle_command(self, msg, msg.command, params)

    def ack(self, request: mavlink.MAVLink_message, command: int, result: int) -> None:
        header = request.get_header()
        self.send_message(
            mavlink.MAVLink_command_ack_message(
                command, result, 0, 0, header.srcSystem, header.srcComponent
            )
        )

    def set_stream_interval(self, message_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: −1 off, 0 default, > 0 interval in µs."""
        name = _MSG_NAMES.get(message_id)
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(interval_us):
            self._reject_fields("non-finite message interval")
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            rate = 0.0
        elif interval_us == 0:
            rate = DEFAULT_STREAM_RATES_HZ[name]
        else:
            rate = min(1e6 / interval_us, 1000.0)
        self._change_setting(STREAM_PARAM_IDS[name], rate)
        return mavlink.MAV_RESULT_ACCEPTED

    def stream_interval_us(self, message_id: int) -> int:
        name = _MSG_NAMES.get(message_id)
        if name is None:
            return 0
        rate = self.settings.stream_rates_hz.get(name, 0.0)
        return round(1e6 / rate) if rate > 0 else -1

    def message_name(self, message_id: int) -> str | None:
        return _MSG_NAMES.get(message_id)

    # --- parameters --------------------------------------------------------------------

    def _param_value(self, index: int) -> mavlink.MAVLink_message:
        pid = PARAM_IDS[index]
        return mavlink.MAVLink_param_value_message(
            pid.encode("ascii"),
            get_param(self.settings, pid),
            mavlink.MAV_PARAM_TYPE_REAL32,
            len(PARAM_IDS),
            index,
        )

    def _param_event(self, event: ParamEvent) -> None:
        self.param_state = PARAM_TABLE[(self.param_state, event)]

    def _on_param_request_list(self, msg: mavlink.MAVLink_message) -> None:
        if self._for_us(msg):
            self._param_event(ParamEvent.REQUEST_LIST)
            self._param_queue = list(range(len(PARAM_IDS)))
            self._drain_params()

    def _drain_params(self) -> None:
        if self.param_state is not ParamState.LISTING:
            return
        batch, self._param_queue = (
            self._param_queue[:PARAM_VALUES_PER_TICK],
            self._param_queue[PARAM_VALUES_PER_TICK:],
        )
        for index in batch:
            self.send_message(self._param_value(index))
        if not self._param_queue:
            self._param_event(ParamEvent.LIST_DRAINED)

    def _param_id(self, raw: object) -> str | None:
        text = raw.decode("ascii", "replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
        text = text.rstrip("\x00")
        if not text or len(text) > 16 or not text.isprintable():
            self._reject_fields("malformed param id")
            return None
        return text

    def _on_param_request_read(self, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        self._param_event(ParamEvent.READ)
        if msg.param_index >= 0:
            index: int | None = msg.param_index if msg.param_index < len(PARAM_IDS) else None
        else:
            pid = self._param_id(msg.param_id)
            index = None if pid is None else param_index(pid)
        if index is None:
            self._warn("unknown_param", "no such parameter")
            return
        self.send_message(self._param_value(index))

    def _on_param_set(self, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        self._param_event(ParamEvent.SET)
        pid = self._param_id(msg.param_id)
        if pid is None:
            return
        index = param_index(pid)
        if index is None:
            self._warn("unknown_param", f"no parameter {pid}")
            return
        value = float(msg.param_value)
        try:
            self._change_setting(pid, value)
        except ParamRejectedError as exc:
            if not math.isfinite(value):
                self.counters.bad_fields += 1
            self._warn("param_rejected", f"{pid}: {exc}"[:50])
        self.send_message(self._param_value(index))  # echo: the new value, or the unchanged one

    def _change_setting(self, pid: str, value: float) -> None:
        settings = set_param(self.settings, pid, value)
        if settings == self.settings:
            return
        old_rates = self.settings.stream_rates_hz
        self.settings = settings
        for name, rate in settings.stream_rates_hz.items():
            if rate != old_rates.get(name):
                self._next_due[name] = self._now
        self._events.append(SettingsChanged(self._now, pid, settings))
        _log.info("sysid %d: %s = %g", self.config.sysid, pid, get_param(settings, pid))

    # --- mission, time, ping -------------------------------------------------------------

    def _on_mission(self, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        name = msg.get_type()
        if name == "MISSION_REQUEST_LIST":
            event = MissionEvent.REQUEST_LIST
        elif name == "MISSION_COUNT":
            event = MissionEvent.UPLOAD_EMPTY if msg.count == 0 else MissionEvent.UPLOAD_ITEMS
        elif name == "MISSION_CLEAR_ALL":
            event = MissionEvent.CLEAR_ALL
        else:
            event = MissionEvent.REQUEST_ITEM
        reply = MISSION_TABLE[event]
        header = msg.get_header()
        mission_type = getattr(msg, "mission_type", 0)
        if reply is MissionReply.COUNT_ZERO:
            self.send_message(
                mavlink.MAVLink_mission_count_message(
                    header.srcSystem, header.srcComponent, 0, mission_type
                )
            )
            return
        result = {
            MissionReply.ACK_ACCEPTED: mavlink.MAV_MISSION_ACCEPTED,
            MissionReply.ACK_NO_SPACE: mavlink.MAV_MISSION_NO_SPACE,
            MissionReply.ACK_INVALID_SEQUENCE: mavlink.MAV_MISSION_INVALID_SEQUENCE,
        }[reply]
        self.send_message(
            mavlink.MAVLink_mission_ack_message(
                header.srcSystem, header.srcComponent, result, mission_type
            )
        )

    def _on_timesync(self, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            self.send_message(mavlink.MAVLink_timesync_message(round(self._now * 1e9), msg.ts1))

    def _on_ping(self, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system == 0:
            header = msg.get_header()
            self.send_message(
                mavlink.MAVLink_ping_message(
                    msg.time_usec, msg.seq, header.srcSystem, header.srcComponent
                )
            )
