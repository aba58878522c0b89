"""Telemetry messages of the vehicle endpoint: vehicle state → MAVLink messages.

Pure functions of a :class:`Telemetry` snapshot and the settings (the streamed messages,
as their constructors' arguments: a tick's frames are packed from them without pymavlink's
message objects, :func:`uavlink.mavlink.wire.pack_args`),
of the mode and arming state (HEARTBEAT), of the endpoint's counters (SYS_STATUS) and of
the system id (AUTOPILOT_VERSION); the endpoint packs and schedules them. Frames follow
docs/reference/conventions.md: MAVLink NED is ``(x, y, −z)`` of the model frame; ATTITUDE
is the body attitude that the applied inputs ``[φ, L, T]`` imply through
:func:`uavlink.core.inversion.attitude_setpoint` (the wind axes pitched up by the angle of
attack), so a client reading ATTITUDE and the inverse mapping of docs/vehicle.md
("Setpoints") gets the inputs back.
The maths is the scalar one-vehicle form of the core (:mod:`uavlink.core.model`, :mod:`uavlink.core.frames`, :mod:`uavlink.core.inversion`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from uavlink import __version__
from uavlink.core.airframe import AirframeParams
from uavlink.core.battery import BatteryReading
from uavlink.core.frames import Quaternion, euler_from_quaternion, ned_from_model
from uavlink.core.geodesy import Home, location
from uavlink.core.inversion import attitude_setpoint
from uavlink.core.model import Vec3, derivative, velocity
from uavlink.mavlink.states import CUSTOM_MODE, Mode

__all__ = [
    "GPS_EPH_CM",
    "GPS_EPV_CM",
    "GPS_SATELLITES",
    "Args",
    "Telemetry",
    "TelemetrySettings",
    "attitude_args",
    "attitude_quaternion_args",
    "attitude_target_args",
    "autopilot_version_message",
    "battery_status_args",
    "extended_sys_state_args",
    "global_position",
    "global_position_args",
    "gps_raw_args",
    "heartbeat_message",
    "home_position_args",
    "local_position_args",
    "sys_status_message",
    "system_time_args",
    "vfr_hud_args",
]

# The simulated GPS: a 3-D fix with these figures (a good open-sky receiver).
GPS_SATELLITES = 12
GPS_EPH_CM = 80  # HDOP 0.8
GPS_EPV_CM = 120  # VDOP 1.2
GPS_H_ACC_MM = 500
GPS_V_ACC_MM = 800
GPS_VEL_ACC_MMPS = 100
_FULL = BatteryReading(1.0, 0.0, 0.0, 0.0)


_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


class TelemetrySettings(Protocol):
    """What the messages read of the vehicle's settings
    (:class:`uavlink.mavlink.params.VehicleSettings`; a protocol here, because the
    parameter table imports the stream table, which imports this module)."""

    @property
    def airframe(self) -> AirframeParams: ...
    @property
    def home_lat_deg(self) -> float: ...
    @property
    def home_lon_deg(self) -> float: ...
    @property
    def home_alt_m(self) -> float: ...
    @property
    def battery_voltage_v(self) -> float: ...
    @property
    def battery_low_pct(self) -> float: ...


@dataclass(frozen=True)
class Telemetry:
    """What the vehicle is doing at simulation time ``t_s``.

    ``state`` ``[x, y, z, V, χ, γ]``; ``inputs`` the ``[φ, L, T]`` actually applied (after the
    airframe limits); ``target_inputs`` what the active mode commanded (before limits),
    reported as ATTITUDE_TARGET. Sequences of floats (the simulation passes tuples).
    """

    t_s: float
    state: Sequence[float]
    inputs: Sequence[float]
    target_inputs: Sequence[float]
    settings: TelemetrySettings = field(repr=False)
    battery: BatteryReading = _FULL
    airborne: bool = True  # EXTENDED_SYS_STATE's landed state
    home_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # model frame: RTL's destination

    @cached_property
    def attitude(self) -> Quaternion:
        """Body quaternion (w, x, y, z), body → NED."""
        q, _ = attitude_setpoint(self.state, self.inputs, self.settings.airframe)
        return q

    @cached_property
    def target(self) -> tuple[Quaternion, float]:
        return attitude_setpoint(self.state, self.target_inputs, self.settings.airframe)

    @cached_property
    def euler(self) -> Vec3:
        return euler_from_quaternion(self.attitude)

    @cached_property
    def body_rates(self) -> Vec3:
        """Approximate body rates (p, q, r) in rad/s from χ̇, γ̇ (Eqs. 5–6), zero roll rate."""
        d = derivative(self.state, self.inputs, self.settings.airframe)
        chi_dot, gamma_dot = d[4], d[5]
        roll, pitch, _ = self.euler
        p = -math.sin(pitch) * chi_dot
        q = math.cos(roll) * gamma_dot + math.sin(roll) * math.cos(pitch) * chi_dot
        r = -math.sin(roll) * gamma_dot + math.cos(roll) * math.cos(pitch) * chi_dot
        return p, q, r

    @cached_property
    def velocity_ned(self) -> Vec3:
        return ned_from_model(velocity(self.state))

    @property
    def time_boot_ms(self) -> int:
        return _clamp_int(round(self.t_s * 1000.0), 0, 2**32 - 1)


def global_position(
    settings: TelemetrySettings, state: Sequence[float]
) -> tuple[float, float, float]:
    """(lat°, lon°, alt m AMSL) of a model-frame position, flat earth around home."""
    home = Home(settings.home_lat_deg, settings.home_lon_deg, settings.home_alt_m)
    return location(home, state[:3])


def _clamp_int(value: float, low: int, high: int) -> int:
    if not math.isfinite(value):
        return low if value < 0 else high
    return int(min(max(round(value), low), high))


def _i16(value: float) -> int:
    return _clamp_int(value, -32768, 32767)


def _i32(value: float) -> int:
    return _clamp_int(value, -(2**31), 2**31 - 1)


def _heading_cdeg(yaw_rad: float) -> int:
    return _clamp_int(math.degrees(yaw_rad) % 360.0 * 100.0, 0, 35999)


# --- the streamed messages: one builder each, (snapshot, Unix time of t = 0) -> the
# message's constructor arguments (uavlink.mavlink.streams makes or packs it from them) ---

Args = tuple[Any, ...]


def attitude_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    roll, pitch, yaw = tel.euler
    p, q, r = tel.body_rates
    return (tel.time_boot_ms, roll, pitch, yaw, p, q, r)


def attitude_quaternion_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    w, x, y, z = (float(c) for c in tel.attitude)
    p, q, r = tel.body_rates
    return (tel.time_boot_ms, w, x, y, z, p, q, r, [1.0, 0.0, 0.0, 0.0])


def local_position_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    north, east, down = ned_from_model(
        (float(tel.state[0]), float(tel.state[1]), float(tel.state[2]))
    )
    v = tel.velocity_ned
    return (tel.time_boot_ms, north, east, down, float(v[0]), float(v[1]), float(v[2]))


def global_position_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    st = tel.state
    lat, lon, alt = global_position(tel.settings, st)
    v = tel.velocity_ned
    return (
        tel.time_boot_ms,
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        _i32(float(st[2]) * 1000.0),
        _i16(v[0] * 100.0),
        _i16(v[1] * 100.0),
        _i16(v[2] * 100.0),
        _heading_cdeg(float(st[4])),
    )


def gps_raw_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    """A perfect 3-D fix of the model's position: :data:`GPS_SATELLITES` satellites,
    eph/epv :data:`GPS_EPH_CM`/:data:`GPS_EPV_CM` (HDOP/VDOP × 100), ground speed
    ``V cos γ`` and course χ."""
    st = tel.state
    lat, lon, alt = global_position(tel.settings, st)
    ground_speed = float(st[3]) * math.cos(float(st[5]))
    return (
        _clamp_int(tel.t_s * 1e6, 0, 2**64 - 1),
        mavlink.GPS_FIX_TYPE_3D_FIX,
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        GPS_EPH_CM,
        GPS_EPV_CM,
        _clamp_int(ground_speed * 100.0, 0, 65534),
        _heading_cdeg(float(st[4])),
        GPS_SATELLITES,
        _i32(alt * 1000.0),  # alt_ellipsoid: the flat earth has no geoid separation
        GPS_H_ACC_MM,
        GPS_V_ACC_MM,
        GPS_VEL_ACC_MMPS,
        0,
        0,
    )


def vfr_hud_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    s, st = tel.settings, tel.state
    speed, chi, gamma = float(st[3]), float(st[4]), float(st[5])
    throttle = _clamp_int(100.0 * float(tel.inputs[2]) / s.airframe.thrust_max_n, 0, 100)
    heading = _clamp_int(math.degrees(chi) % 360.0, 0, 359)
    return (
        speed,
        speed * math.cos(gamma),
        heading,
        throttle,
        s.home_alt_m + float(st[2]),
        speed * math.sin(gamma),
    )


def attitude_target_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    q_t, thrust = tel.target
    return (
        tel.time_boot_ms,
        mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        [float(c) for c in q_t],
        0.0,
        0.0,
        0.0,
        thrust,
    )


def system_time_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    return (_clamp_int((unix_epoch_s + tel.t_s) * 1e6, 0, 2**64 - 1), tel.time_boot_ms)


def home_position_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    """HOME_POSITION: RTL's destination (the model origin until DO_SET_HOME moves it)."""
    lat, lon, alt = global_position(tel.settings, tel.home_m)
    north, east, down = ned_from_model(tel.home_m)
    return (
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        north,
        east,
        down,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        _clamp_int(tel.t_s * 1e6, 0, 2**64 - 1),
    )


def extended_sys_state_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    landed = mavlink.MAV_LANDED_STATE_IN_AIR if tel.airborne else mavlink.MAV_LANDED_STATE_ON_GROUND
    return (mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def battery_status_args(tel: Telemetry, unix_epoch_s: float) -> Args:
    """BATTERY_STATUS of the battery model (:mod:`uavlink.core.battery`): the pack voltage
    in ``voltages`` as MAVLink has it for a pack above 65.534 V (cell 0 full at 65534 mV,
    the rest in the next cells), current, mAh and hJ consumed, charge left."""
    b = tel.battery
    cells = _voltage_cells(b.voltage_v)
    consumed_mah = b.energy_used_j / max(tel.settings.battery_voltage_v, 1e-6) / 3.6
    return (
        0,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        32767,  # temperature unknown
        cells[:10],
        _current_ca(b),
        _i32(consumed_mah),
        _i32(b.energy_used_j / 100.0),
        _battery_pct(b),
        0,
        _charge_state(b, tel.settings.battery_low_pct),
        cells[10:],
    )


def _voltage_cells(voltage_v: float) -> list[int]:
    """14 cells (``voltages`` and ``voltages_ext``) holding ``voltage_v`` in mV, 65534 a
    cell, unused ones UINT16_MAX (``voltages``) or 0 (``voltages_ext``)."""
    left = _clamp_int(voltage_v * 1000.0, 0, 14 * 65534)
    cells: list[int] = []
    while left > 0 and len(cells) < 14:
        cells.append(min(left, 65534))
        left -= cells[-1]
    return cells + [65535] * (10 - len(cells)) + [0] * (14 - max(len(cells), 10))


def _current_ca(b: BatteryReading) -> int:
    """The current in cA, or −1 ("not sent") above the int16 field's 327.67 A: a heavy
    airframe on a low-voltage pack draws more than MAVLink's battery fields hold."""
    ca = b.current_a * 100.0
    return _clamp_int(ca, 0, 32767) if 0.0 <= ca <= 32767.0 else -1


def _battery_pct(b: BatteryReading) -> int:
    return _clamp_int(100.0 * b.remaining, 0, 100)


def _charge_state(b: BatteryReading, low_pct: float) -> int:
    pct = 100.0 * b.remaining
    if pct <= 0.0:
        return mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    if pct <= low_pct:
        return mavlink.MAV_BATTERY_CHARGE_STATE_LOW
    return mavlink.MAV_BATTERY_CHARGE_STATE_OK


def sys_status_message(
    errors_comm: int,
    drop_rate_cpct: int,
    counts: tuple[int, int, int, int],
    battery: BatteryReading | None = None,
) -> mavlink.MAVLink_message:
    """SYS_STATUS with the endpoint's counters (docs/vehicle.md, "Bad input and counters"):
    ``counts`` are the four ``errors_count1..4``; the battery's voltage (UINT16_MAX when
    above the field's 65.534 V: BATTERY_STATUS has it), current and charge left."""
    c1, c2, c3, c4 = (_clamp_int(c, 0, 65535) for c in counts)
    sensors = _SENSORS | (mavlink.MAV_SYS_STATUS_SENSOR_BATTERY if battery is not None else 0)
    voltage_mv, current_ca, remaining = 65535, -1, -1
    if battery is not None:
        mv = battery.voltage_v * 1000.0
        voltage_mv = _clamp_int(mv, 0, 65534) if mv <= 65534 else 65535
        current_ca = _current_ca(battery)
        remaining = _battery_pct(battery)
    return mavlink.MAVLink_sys_status_message(
        sensors,
        sensors,
        sensors,
        0,
        voltage_mv,
        current_ca,
        remaining,
        _clamp_int(drop_rate_cpct, 0, 10000),
        _clamp_int(errors_comm, 0, 65535),
        c1,
        c2,
        c3,
        c4,
    )


def heartbeat_message(
    mode: Mode, armed: bool, status: int | None = None
) -> mavlink.MAVLink_message:
    """The vehicle's HEARTBEAT: a fixed wing with custom modes in PX4's layout
    (docs/vehicle.md, "Heartbeat and modes"); GUIDED is set in OFFBOARD. ``status``: the
    MAV_STATE (default ACTIVE if armed, else STANDBY; a crashed vehicle's FLIGHT_TERMINATION)."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is Mode.OFFBOARD:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    elif mode in (Mode.AUTO, Mode.LOITER, Mode.RTL):
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if status is None:
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_FIXED_WING,
        mavlink.MAV_AUTOPILOT_GENERIC,
        base,
        CUSTOM_MODE[mode],
        status,
        3,
    )


def autopilot_version_message(sysid: int) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION: the capabilities the endpoint implements and the package's version
    as ``flight_sw_version`` (major, minor, patch, 0xFF = release)."""
    major, minor, patch = (int(p) for p in [*__version__.split("."), "0", "0"][:3])
    version = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
    return mavlink.MAVLink_autopilot_version_message(
        _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, sysid
    )
