"""Setpoint messages of the vehicle endpoint, validated into events (docs/vehicle.md,
"Setpoints"): SET_ATTITUDE_TARGET → :class:`AttitudeSetpoint`, an acceleration-only
SET_POSITION_TARGET_LOCAL_NED → :class:`AccelerationSetpoint` (the ``u`` of Eq. 7).

Pure functions of the message: each returns the event (``None`` if the message is
dropped) and the problem to count and warn about (``None`` if there is none; a clamped
value gives both an event and a problem). Whether the message is addressed to the vehicle
is the endpoint's check, made before.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from uavlink.mavlink.events import AccelerationSetpoint, AttitudeSetpoint, Problem

__all__ = [
    "ACCEL_MAX_MPS2",
    "QUATERNION_NORM_TOLERANCE",
    "acceleration_setpoint",
    "attitude_setpoint",
    "bad_fields",
]

QUATERNION_NORM_TOLERANCE = 0.1  # |‖q‖ − 1| above this: rejected; below: normalised
ACCEL_MAX_MPS2 = 100.0  # acceleration setpoints are scaled down to this norm

_ATT_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_POS_VEL_IGNORE = 0b111111
_ACCEL_BITS = 0b1111000000  # AX, AY, AZ ignore bits and FORCE_SET: all must be clear


def bad_fields(what: str) -> Problem:
    """A message dropped for a field's value (NaN/Inf, out of range)."""
    return Problem("bad_fields", "bad_fields", f"rejected {what}")


def attitude_setpoint(
    msg: mavlink.MAVLink_message, t_s: float
) -> tuple[AttitudeSetpoint | None, Problem | None]:
    """A SET_ATTITUDE_TARGET received at ``t_s``: its quaternion normalised (within
    :data:`QUATERNION_NORM_TOLERANCE` of unit norm), its thrust clamped to [0, 1]."""
    if msg.type_mask & _ATT_IGNORE:
        return None, Problem(
            "unsupported", "unsupported_setpoint", "rate-only attitude targets are not flown"
        )
    w, x, y, z = (float(c) for c in msg.q)  # plain floats: this runs at setpoint rate
    if not all(map(math.isfinite, (w, x, y, z))):
        return None, bad_fields("non-finite attitude quaternion")
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        return None, bad_fields(f"attitude quaternion of norm {norm:.3g}")
    thrust: float | None = None
    problem = None
    if not msg.type_mask & _THROTTLE_IGNORE:
        thrust = float(msg.thrust)
        if not math.isfinite(thrust):
            return None, bad_fields("non-finite thrust")
        if not 0.0 <= thrust <= 1.0:
            problem = Problem("clamped", "clamped", f"thrust {thrust:.3g} clamped to [0, 1]")
            thrust = min(max(thrust, 0.0), 1.0)
    q = (w / norm, x / norm, y / norm, z / norm)
    return AttitudeSetpoint(t_s, q, thrust, int(msg.time_boot_ms)), problem


def acceleration_setpoint(
    msg: mavlink.MAVLink_message, t_s: float
) -> tuple[AccelerationSetpoint | None, Problem | None]:
    """A SET_POSITION_TARGET_LOCAL_NED received at ``t_s``, if it sets only an acceleration
    (in LOCAL_NED or LOCAL_OFFSET_NED): NED turned into the model frame (x, y, −z), scaled
    down to :data:`ACCEL_MAX_MPS2`."""
    mask = msg.type_mask
    frame_ok = msg.coordinate_frame in (
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    )
    if not frame_ok or (mask & _POS_VEL_IGNORE) != _POS_VEL_IGNORE or mask & _ACCEL_BITS:
        return None, Problem(
            "unsupported",
            "unsupported_setpoint",
            "only acceleration-only LOCAL_NED targets are flown",
        )
    north, east, down = float(msg.afx), float(msg.afy), float(msg.afz)
    if not all(map(math.isfinite, (north, east, down))):
        return None, bad_fields("non-finite acceleration")
    norm = math.sqrt(north * north + east * east + down * down)
    problem = None
    if norm > ACCEL_MAX_MPS2:
        problem = Problem("clamped", "clamped", f"acceleration {norm:.3g} m/s2 scaled down")
        k = ACCEL_MAX_MPS2 / norm
        north, east, down = k * north, k * east, k * down
    return AccelerationSetpoint(t_s, (north, east, -down), int(msg.time_boot_ms)), problem
