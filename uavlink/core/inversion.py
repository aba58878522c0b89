"""Inversion of the point-mass model (Eqs. 8–10) and the attitude setpoint mapping.

The agent turns a commanded acceleration ``u`` (Eq. 7, ``p̈ = u``) into the inputs
``(φ, L, T)`` of Eqs. 1–6, and those into a MAVLink ``SET_ATTITUDE_TARGET`` (body
quaternion + normalised thrust); the vehicle runs the mapping backwards (docs/vehicle.md,
"Setpoints"). One vehicle, on Python floats (compiled unchanged by the batch engine);
``tests/oracles/inversion.py`` is the independent numpy version the tests compare against.

Eqs. 8–10 are evaluated in the atan2/hypot form (docs/paper-notes.md): with ``a = u + g ẑ``,
``T = m a·e_V + D``, ``φ = atan2(a·e_χ, a·e_γ)``, ``L = m hypot(a·e_χ, a·e_γ)``. The
paper's arctan/cos form divides by ``cos φ`` and loses the sign of the lift; this form
is the same where both are defined (docs/paper-notes.md, "Eqs. 8–10").
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import NamedTuple

from uavlink.core.airframe import AirframeParams
from uavlink.core.frames import Matrix, Quaternion, quaternion_multiply, wind_axes, wind_quaternion
from uavlink.core.model import (
    MIN_SPEED_MPS,
    G,
    Inputs,
    Trig,
    Vec3,
    axes_trig,
    clip,
    drag,
    dynamic_pressure,
    hypot,
    lift_limits,
)

__all__ = [
    "ENVELOPE_TIME_CONSTANT_S",
    "Inversion",
    "Saturation",
    "acceleration",
    "aoa_from_lift",
    "attitude_setpoint",
    "bank_and_aoa",
    "inputs_from_attitude_setpoint",
    "invert",
    "invert_from_trig",
    "lift_from_aoa",
]

# Speed and flight-path envelopes are enforced softly: the commanded rate toward a bound
# is limited so that the state reaches it with this time constant instead of crossing it.
ENVELOPE_TIME_CONSTANT_S = 1.0


class Saturation(enum.IntFlag):
    """Which limit bound in :func:`invert` (bit flags, also logged on ``control``)."""

    NONE = 0
    THRUST_MAX = 1
    THRUST_MIN = 2
    LIFT_CL_MAX = 4
    LOAD_FACTOR = 8
    BANK = 16
    SPEED_MAX = 32
    SPEED_MIN = 64
    FLIGHT_PATH = 128
    ACCEL_NORM = 256  # the formation-keeping acceleration was scaled down (core/law.py)

    @staticmethod
    def names(mask: int) -> list[str]:
        """Flag names set in ``mask``, lowest bit first (``[]`` for none)."""
        if 0 <= mask < len(_NAMES):
            return list(_NAMES[mask])
        return [flag.name.lower() for flag in Saturation if flag and mask & flag and flag.name]


# Saturation.names of every mask of the defined flags, looked up once per control payload
# (enum.Flag operations cost ~1 µs each, nine per call).
_NAMES: tuple[tuple[str, ...], ...] = tuple(
    tuple(f.name.lower() for f in Saturation if f and mask & f.value and f.name)
    for mask in range(2 * int(Saturation.ACCEL_NORM))
)


# The flags as plain ints, which compiled code takes.
_SPEED_MAX = int(Saturation.SPEED_MAX)
_SPEED_MIN = int(Saturation.SPEED_MIN)
_FLIGHT_PATH = int(Saturation.FLIGHT_PATH)
_BANK = int(Saturation.BANK)
_LIFT_CL_MAX = int(Saturation.LIFT_CL_MAX)
_LOAD_FACTOR = int(Saturation.LOAD_FACTOR)
_THRUST_MAX = int(Saturation.THRUST_MAX)
_THRUST_MIN = int(Saturation.THRUST_MIN)


class Inversion(NamedTuple):
    """Result of :func:`invert`: ``inputs`` ``(φ, L, T)`` within every limit, the
    :class:`Saturation` mask, and the acceleration the inputs really give (Eq. 7), so
    ``|u − achieved|`` says by how much the limits cut ``u``."""

    inputs: Inputs
    saturation: int
    achieved: Vec3


def acceleration(state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams) -> Vec3:
    """Inertial acceleration ``p̈`` that inputs ``(φ, L, T)`` give (Eqs. 1–6, 7)."""
    drag_n = drag(state[2], state[3], inputs[1], airframe)
    return _acceleration(wind_axes(axes_trig(state)), inputs, drag_n, airframe.mass_kg)


def _acceleration(axes: Matrix, inputs: Sequence[float], drag_n: float, m: float) -> Vec3:
    """Eq. 7 in the wind axes ``(e_V, e_χ, e_γ)``, given the drag of the lift ``inputs[1]``:
    ``p̈ = (T − D)/m e_V + (L/m)(sin φ e_χ + cos φ e_γ) − g ẑ``."""
    e_v, e_chi, e_gamma = axes
    phi, lift, thrust = inputs[0], inputs[1], inputs[2]
    along = (thrust - drag_n) / m
    side = lift / m * math.sin(phi)
    normal = lift / m * math.cos(phi)
    return (
        along * e_v[0] + side * e_chi[0] + normal * e_gamma[0],
        along * e_v[1] + side * e_chi[1] + normal * e_gamma[1],
        along * e_v[2] + side * e_chi[2] + normal * e_gamma[2] - G,
    )


def _soft_envelope(
    accel: float, gravity: float, rate_max: float, rate_min: float
) -> tuple[float, int]:
    """The acceleration component ``accel`` with the rate it gives, ``accel − gravity``,
    limited to ``[rate_min, rate_max]``; and which bound bound (1 upper, −1 lower, 0 none)."""
    if accel - gravity > rate_max:
        return rate_max + gravity, 1
    if accel - gravity < rate_min:
        return rate_min + gravity, -1
    return accel, 0


def invert(u: Sequence[float], state: Sequence[float], airframe: AirframeParams) -> Inversion:
    """Eqs. 8–10: inputs ``(φ, L, T)`` that realise the acceleration ``u``.

    Limits, in this order, each recorded in ``saturation``: the speed envelope and the
    flight-path envelope (soft, :data:`ENVELOPE_TIME_CONSTANT_S`), bank ``|φ| ≤ φ_max``
    (lift projected onto the clamped bank plane), lift ``≤ q̄ S C_L,max`` and
    ``≤ n_max m g``, thrust in ``[0, T_max]``. Without saturation ``achieved == u``.
    """
    return invert_from_trig(u, state, axes_trig(state), airframe)


def invert_from_trig(
    u: Sequence[float], state: Sequence[float], trig: Trig, airframe: AirframeParams
) -> Inversion:
    """:func:`invert` given ``trig = axes_trig(state)``, already computed."""
    m = airframe.mass_kg
    speed, gamma, z = state[3], state[5], state[2]
    axes = wind_axes(trig)
    e_v, e_chi, e_gamma = axes
    a0, a1, a2 = u[0], u[1], u[2] + G  # a = u + g ẑ
    a_v = a0 * e_v[0] + a1 * e_v[1] + a2 * e_v[2]
    a_chi = a0 * e_chi[0] + a1 * e_chi[1] + a2 * e_chi[2]
    a_gamma = a0 * e_gamma[0] + a1 * e_gamma[1] + a2 * e_gamma[2]
    flags = 0
    tau = ENVELOPE_TIME_CONSTANT_S

    # Speed envelope on V̇ = u·e_V = a_V − g sin γ.
    g_along = G * math.sin(gamma)
    a_v, side = _soft_envelope(
        a_v, g_along, (airframe.speed_max_mps - speed) / tau, (airframe.speed_min_mps - speed) / tau
    )
    flags |= _SPEED_MAX if side > 0 else (_SPEED_MIN if side < 0 else 0)

    # Flight-path envelope on V γ̇ = a_γ − g cos γ.
    g_normal = G * math.cos(gamma)
    a_gamma, side = _soft_envelope(
        a_gamma,
        g_normal,
        speed * (airframe.flight_path_max_rad - gamma) / tau,
        speed * (-airframe.flight_path_max_rad - gamma) / tau,
    )
    flags |= _FLIGHT_PATH if side != 0 else 0

    # Eqs. 8–9 (atan2/hypot form), lift projected onto a clamped bank plane.
    phi = math.atan2(a_chi, a_gamma)
    lift = m * hypot(a_chi, a_gamma)
    bank_max = airframe.bank_max_rad
    if abs(phi) > bank_max:
        phi = clip(phi, -bank_max, bank_max)
        lift = m * max(a_chi * math.sin(phi) + a_gamma * math.cos(phi), 0.0)
        flags |= _BANK

    aero_max, load_max = lift_limits(z, speed, airframe)
    l_max = min(aero_max, load_max)
    if lift > l_max:
        flags |= _LIFT_CL_MAX if aero_max <= load_max else _LOAD_FACTOR
        lift = l_max

    # Eq. 10, with the drag of the lift actually commanded.
    drag_n = drag(z, speed, lift, airframe)
    thrust = m * a_v + drag_n
    if thrust > airframe.thrust_max_n:
        flags |= _THRUST_MAX
    if thrust < 0.0:
        flags |= _THRUST_MIN
    thrust = clip(thrust, 0.0, airframe.thrust_max_n)

    inputs = (phi, lift, thrust)
    # The achieved acceleration (what acceleration() gives) from the axes and drag above.
    return Inversion(inputs, flags, _acceleration(axes, inputs, drag_n, m))


# --- the attitude setpoint mapping (docs/vehicle.md, "Setpoints") -----------------------


def lift_from_aoa(
    alpha_rad: float, altitude_m: float, speed_mps: float, airframe: AirframeParams
) -> float:
    """``L = q̄ S C_Lα α`` with ``0 ≤ C_L ≤ C_L,max`` (the model has no negative lift)."""
    cl = clip(airframe.lift_slope_per_rad * alpha_rad, 0.0, airframe.cl_max)
    return dynamic_pressure(altitude_m, speed_mps) * airframe.wing_area_m2 * cl


def aoa_from_lift(
    lift_n: float, altitude_m: float, speed_mps: float, airframe: AirframeParams
) -> float:
    """``α = L / (q̄ S C_Lα)``, the inverse of :func:`lift_from_aoa` below ``C_L,max``."""
    qs = dynamic_pressure(altitude_m, max(speed_mps, MIN_SPEED_MPS)) * airframe.wing_area_m2
    return lift_n / (qs * airframe.lift_slope_per_rad)


def attitude_setpoint(
    state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams
) -> tuple[Quaternion, float]:
    """``(φ, L, T)`` → (body quaternion, thrust fraction) for SET_ATTITUDE_TARGET.

    The body attitude is the wind attitude (yaw χ, pitch γ, bank φ) pitched up by the
    angle of attack that makes the lift: ``q = q(χ, γ, φ) ⊗ q_y(α)`` (zero sideslip).
    """
    alpha = aoa_from_lift(inputs[1], state[2], state[3], airframe)
    q_wind = wind_quaternion(state[4], state[5], inputs[0])
    half = 0.5 * alpha
    q = quaternion_multiply(q_wind, (math.cos(half), 0.0, math.sin(half), 0.0))
    return q, clip(inputs[2] / airframe.thrust_max_n, 0.0, 1.0)


def bank_and_aoa(q: Sequence[float], chi: float, gamma: float) -> tuple[float, float]:
    """Bank φ and angle of attack α of body attitude ``q`` relative to the wind axes (χ, γ)
    (``q`` need not be normalised).

    ``R_wind(χ, γ, 0)ᵀ R(q) = R_x(φ) R_y(α)`` exactly for attitudes built by
    :func:`attitude_setpoint`; for any other attitude this is its least-squares reading
    (the sideslip part is ignored). ``R_windᵀ R_body`` is evaluated as the matrix of the
    relative quaternion ``q_wind* ⊗ q / ‖q‖`` (a third of the arithmetic of two matrices).
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    cw, cx, cy, cz = wind_quaternion(chi, gamma, 0.0)
    rw, rx, ry, rz = quaternion_multiply(
        (cw, -cx, -cy, -cz), (w / norm, x / norm, y / norm, z / norm)
    )
    rel_21 = 2 * (ry * rz + rw * rx)
    rel_11 = 1 - 2 * (rx * rx + rz * rz)
    rel_02 = 2 * (rx * rz + rw * ry)
    rel_00 = 1 - 2 * (ry * ry + rz * rz)
    return math.atan2(rel_21, rel_11), math.atan2(rel_02, rel_00)


def inputs_from_attitude_setpoint(
    state: Sequence[float], q: Sequence[float], thrust_fraction: float, airframe: AirframeParams
) -> Inputs:
    """The vehicle's side of the setpoint mapping: (``q``, thrust ∈ [0, 1]) → ``(φ, L, T)``
    (φ not yet clamped)."""
    phi, alpha = bank_and_aoa(q, state[4], state[5])
    lift = lift_from_aoa(alpha, state[2], state[3], airframe)
    return phi, lift, clip(thrust_fraction, 0.0, 1.0) * airframe.thrust_max_n
