"""Scalar single-vehicle kernels: the maths of :mod:`uavlink.core.dynamics`, :mod:`uavlink.core.inversion`
and :mod:`uavlink.core.frames` for *one* vehicle, with the :mod:`math` module.

The vectorised core is built for ``(N, …)`` arrays; at N = 1 each call pays numpy's
per-call overhead (a few hundred µs per RK4 step or inversion), which limits a SITL
vehicle process to ~18× real time. These functions compute the same expressions, in the
same order (except :func:`bank_and_aoa`, which composes quaternions instead of multiplying
two matrices), on Python floats: 10–30× faster at N = 1 (RK4 step with 2 sub-steps
~20 µs, inversion ~10 µs). A process flying one vehicle (``uavlink/vehicles/sim.py``) or an agent
controlling one uses them instead. ``tests/test_single.py`` checks them against the
vectorised versions over random states and inputs (agreement within 1e-9 relative,
identical saturation flags); a change to the maths must be made in both places.

Conventions are those of the core: a state is ``(x, y, z, V, χ, γ)`` (metres, m/s,
radians; x north, y east, z up), inputs are ``(φ, L, T)`` (rad, N, N), vectors are in the
model frame, quaternions are ``(w, x, y, z)`` body → NED. Every function takes any
sequence of floats and returns tuples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from uavlink.core.airframe import AirframeParams
from uavlink.core.dynamics import (
    _ISA_EXPONENT,
    _LAPSE_K_PER_M,
    _MIN_COS_GAMMA,
    _MIN_SPEED_MPS,
    _RHO0,
    _T0_K,
    G,
)
from uavlink.core.inversion import ENVELOPE_TIME_CONSTANT_S, Saturation

__all__ = [
    "Inputs",
    "Inversion",
    "Quaternion",
    "State",
    "Vec3",
    "acceleration",
    "air_density",
    "aoa_from_lift",
    "attitude_setpoint",
    "axes_trig",
    "bank_and_aoa",
    "derivative",
    "drag",
    "dynamic_pressure",
    "euler_from_quaternion",
    "inputs_from_attitude_setpoint",
    "invert",
    "invert_from_trig",
    "level_trim",
    "lift_from_aoa",
    "lift_max",
    "limit_inputs",
    "quaternion_multiply",
    "step",
    "step_from_velocity",
    "velocity",
    "velocity_from_trig",
    "wind_quaternion",
    "wrap_angle",
]

State = tuple[float, float, float, float, float, float]
Inputs = tuple[float, float, float]
Vec3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
Trig = tuple[float, float, float, float]  # cos χ, sin χ, cos γ, sin γ

_DENSITY_SLOPE = _LAPSE_K_PER_M / _T0_K
_DENSITY_EXPONENT = _ISA_EXPONENT - 1.0
_TWO_PI = 2.0 * math.pi

_SPEED_MAX = int(Saturation.SPEED_MAX)
_SPEED_MIN = int(Saturation.SPEED_MIN)
_FLIGHT_PATH = int(Saturation.FLIGHT_PATH)
_BANK = int(Saturation.BANK)
_LIFT_CL_MAX = int(Saturation.LIFT_CL_MAX)
_LOAD_FACTOR = int(Saturation.LOAD_FACTOR)
_THRUST_MAX = int(Saturation.THRUST_MAX)
_THRUST_MIN = int(Saturation.THRUST_MIN)


def _hypot(x: float, y: float) -> float:
    """``√(x² + y²)``: CPython's ``math.hypot`` is its own (more exact) algorithm, which
    compiled code (uavlink.kernels) does not reproduce; this form it does, bit for bit.
    No overflow concern at flight magnitudes."""
    return math.sqrt(x * x + y * y)


def _clip(value: float, low: float, high: float) -> float:
    """``np.clip`` for one float (``high`` wins if ``low > high``)."""
    return min(max(value, low), high)


# --- Eqs. 1–6 (uavlink.dynamics) ------------------------------------------------------------


def air_density(altitude_m: float) -> float:
    """ISA troposphere density in kg/m³, altitude clamped to [−1 km, 11 km] (``dynamics.air_density``)."""
    h = min(max(altitude_m, -1000.0), 11000.0)
    return _RHO0 * (1.0 - _DENSITY_SLOPE * h) ** _DENSITY_EXPONENT


def dynamic_pressure(altitude_m: float, speed_mps: float) -> float:
    """q̄ = ½ ρ(z) V², in Pa."""
    return 0.5 * air_density(altitude_m) * speed_mps * speed_mps


def drag(altitude_m: float, speed_mps: float, lift_n: float, airframe: AirframeParams) -> float:
    """Drag polar ``D = q̄ S (C_D0 + K C_L²)`` with ``C_L = L / (q̄ S)``, in N."""
    qs = dynamic_pressure(altitude_m, max(speed_mps, _MIN_SPEED_MPS)) * airframe.wing_area_m2
    return qs * airframe.cd0 + airframe.induced_drag_k * lift_n * lift_n / qs


def lift_max(altitude_m: float, speed_mps: float, airframe: AirframeParams) -> float:
    """Largest lift the airframe can make: min(q̄ S C_L,max, n_max m g), in N."""
    aero = dynamic_pressure(altitude_m, speed_mps) * airframe.wing_area_m2 * airframe.cl_max
    return min(aero, airframe.load_factor_max * airframe.mass_kg * G)


def level_trim(state: Sequence[float], airframe: AirframeParams) -> Inputs:
    """Inputs ``(0, m g cos γ, D + m g sin γ)`` that hold the current V, χ, γ."""
    m = airframe.mass_kg
    gamma = state[5]
    lift = m * G * math.cos(gamma)
    thrust = drag(state[2], state[3], lift, airframe) + m * G * math.sin(gamma)
    return 0.0, lift, _clip(thrust, 0.0, airframe.thrust_max_n)


def limit_inputs(
    state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams
) -> Inputs:
    """Clamp ``(φ, L, T)`` to what the airframe can do at ``state``; a non-finite input
    becomes the level-flight trim's value (``dynamics.limit_inputs``)."""
    phi, lift, thrust = inputs[0], inputs[1], inputs[2]
    if not (math.isfinite(phi) and math.isfinite(lift) and math.isfinite(thrust)):
        trim = level_trim(state, airframe)
        phi = phi if math.isfinite(phi) else trim[0]
        lift = lift if math.isfinite(lift) else trim[1]
        thrust = thrust if math.isfinite(thrust) else trim[2]
    bank = airframe.bank_max_rad
    return (
        _clip(phi, -bank, bank),
        _clip(lift, 0.0, lift_max(state[2], state[3], airframe)),
        _clip(thrust, 0.0, airframe.thrust_max_n),
    )


def derivative(state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams) -> State:
    """Right-hand side of Eqs. 1–6 for held inputs (``dynamics.derivative``)."""
    speed = max(state[3], _MIN_SPEED_MPS)
    chi, gamma = state[4], state[5]
    phi, lift, thrust = inputs[0], inputs[1], inputs[2]
    m = airframe.mass_kg
    cos_gamma = math.cos(gamma)
    sin_gamma = math.sin(gamma)
    qs = (0.5 * airframe.wing_area_m2) * air_density(state[2]) * speed * speed
    drag_n = qs * airframe.cd0 + airframe.induced_drag_k * lift * lift / qs
    horizontal = speed * cos_gamma
    m_speed = m * speed
    return (
        horizontal * math.cos(chi),
        horizontal * math.sin(chi),
        speed * sin_gamma,
        (thrust - drag_n) / m - G * sin_gamma,
        lift * math.sin(phi) / (m_speed * max(cos_gamma, _MIN_COS_GAMMA)),
        (lift * math.cos(phi) - m * G * cos_gamma) / m_speed,
    )


def axes_trig(state: Sequence[float]) -> Trig:
    """``(cos χ, sin χ, cos γ, sin γ)`` of a state: all the trigonometry that the velocity
    and the wind axes need. The ``*_from_trig`` forms below take it, so that a caller that
    needs several of them (the batch engine) computes it once."""
    chi, gamma = state[4], state[5]
    return math.cos(chi), math.sin(chi), math.cos(gamma), math.sin(gamma)


def velocity(state: Sequence[float]) -> Vec3:
    """Inertial velocity from ``(V, χ, γ)`` (Eqs. 1–3)."""
    return velocity_from_trig(state[3], axes_trig(state))


def velocity_from_trig(speed: float, trig: Trig) -> Vec3:
    """Eqs. 1–3 from the speed and :func:`axes_trig`."""
    cos_chi, sin_chi, cos_gamma, sin_gamma = trig
    return (speed * cos_chi * cos_gamma, speed * sin_chi * cos_gamma, speed * sin_gamma)


def step(
    state: Sequence[float],
    inputs: Sequence[float],
    dt_s: float,
    airframe: AirframeParams,
    substeps: int = 1,
) -> State:
    """Advance by ``dt_s`` with inputs held, RK4 in ``substeps`` (``dynamics.step``).

    Inputs are clamped by :func:`limit_inputs` once; Eqs. 1–6 are integrated in their
    Cartesian form ``ṗ = v``, ``v̇ = (T − D)/m e_V + (L/m)(sin φ e_χ + cos φ e_γ) − g ẑ``
    with the wind axes taken from ``v`` by square roots; ``(V, χ, γ)`` are recovered at the
    end (χ from atan2, in (−π, π]).
    """
    return step_from_velocity(state, velocity(state), inputs, dt_s, airframe, substeps)


def step_from_velocity(
    state: Sequence[float],
    vel: Sequence[float],
    inputs: Sequence[float],
    dt_s: float,
    airframe: AirframeParams,
    substeps: int = 1,
) -> State:
    """:func:`step` given ``vel = velocity(state)``, already computed."""
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    phi, lift, thrust = limit_inputs(state, inputs, airframe)
    m = airframe.mass_kg
    side = lift * math.sin(phi) / m  # L sin φ / m
    normal = lift * math.cos(phi) / m  # L cos φ / m
    thrust_over_m = thrust / m
    induced_over_m = airframe.induced_drag_k * lift * lift / m
    half_s = 0.5 * airframe.wing_area_m2
    cd0_over_m = airframe.cd0 / m

    sqrt = math.sqrt

    def accel(z: float, vx: float, vy: float, vz: float) -> Vec3:
        # Conditional expressions instead of min/max (this runs 4 × substeps times a tick);
        # "not x < bound" keeps NaN propagating as np.maximum does.
        h2 = vx * vx + vy * vy
        horizontal = sqrt(h2)
        speed2 = h2 + vz * vz
        speed = sqrt(speed2)
        speed = speed if not speed < _MIN_SPEED_MPS else _MIN_SPEED_MPS
        inv_speed = 1.0 / speed
        h_min = _MIN_COS_GAMMA * speed
        inv_h = 1.0 / (horizontal if not horizontal < h_min else h_min)
        cos_chi, sin_chi = vx * inv_h, vy * inv_h
        sin_gamma, cos_gamma = vz * inv_speed, horizontal * inv_speed
        hz = z if not z < -1000.0 else -1000.0
        hz = hz if not hz > 11000.0 else 11000.0
        qs = half_s * (_RHO0 * (1.0 - _DENSITY_SLOPE * hz) ** _DENSITY_EXPONENT) * speed2
        a_v = (thrust_over_m - qs * cd0_over_m - induced_over_m / qs) * inv_speed
        n_sin = normal * sin_gamma
        return (
            a_v * vx - side * sin_chi - n_sin * cos_chi,
            a_v * vy + side * cos_chi - n_sin * sin_chi,
            a_v * vz + normal * cos_gamma - G,
        )

    h = dt_s / substeps
    half = 0.5 * h
    sixth = h / 6.0
    x, y, z = state[0], state[1], state[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    for _ in range(substeps):
        a1x, a1y, a1z = accel(z, vx, vy, vz)
        v2x, v2y, v2z = vx + half * a1x, vy + half * a1y, vz + half * a1z
        a2x, a2y, a2z = accel(z + half * vz, v2x, v2y, v2z)
        v3x, v3y, v3z = vx + half * a2x, vy + half * a2y, vz + half * a2z
        a3x, a3y, a3z = accel(z + half * v2z, v3x, v3y, v3z)
        v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
        a4x, a4y, a4z = accel(z + h * v3z, v4x, v4y, v4z)
        x = x + sixth * (vx + 2.0 * (v2x + v3x) + v4x)
        y = y + sixth * (vy + 2.0 * (v2y + v3y) + v4y)
        z = z + sixth * (vz + 2.0 * (v2z + v3z) + v4z)
        vx = vx + sixth * (a1x + 2.0 * (a2x + a3x) + a4x)
        vy = vy + sixth * (a1y + 2.0 * (a2y + a3y) + a4y)
        vz = vz + sixth * (a1z + 2.0 * (a2z + a3z) + a4z)
    horizontal = _hypot(vx, vy)
    return (
        x,
        y,
        z,
        _hypot(horizontal, vz),
        math.atan2(vy, vx),
        math.atan2(vz, horizontal),
    )


# --- Eqs. 8–10 (uavlink.inversion) ------------------------------------------------------------


class Inversion(NamedTuple):
    """Result of :func:`invert`: inputs within every limit, :class:`Saturation` mask, and the
    acceleration the inputs really give (Eq. 7)."""

    inputs: Inputs
    saturation: int
    achieved: Vec3


def _wind_axes(trig: Trig) -> tuple[Vec3, Vec3, Vec3]:
    cc, sc, cg, sg = trig
    return (cc * cg, sc * cg, sg), (-sc, cc, 0.0), (-cc * sg, -sc * sg, cg)


def acceleration(state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams) -> Vec3:
    """Inertial acceleration ``p̈`` that inputs ``(φ, L, T)`` give (Eqs. 1–6, 7)."""
    e_v, e_chi, e_gamma = _wind_axes(axes_trig(state))
    drag_n = drag(state[2], state[3], inputs[1], airframe)
    return _acceleration(e_v, e_chi, e_gamma, inputs, drag_n, airframe.mass_kg)


def _acceleration(
    e_v: Vec3, e_chi: Vec3, e_gamma: Vec3, inputs: Sequence[float], drag_n: float, m: float
) -> Vec3:
    """Eq. 7 in the wind axes, given the drag of the lift ``inputs[1]``."""
    phi, lift, thrust = inputs[0], inputs[1], inputs[2]
    along = (thrust - drag_n) / m
    side = lift / m * math.sin(phi)
    normal = lift / m * math.cos(phi)
    return (
        along * e_v[0] + side * e_chi[0] + normal * e_gamma[0],
        along * e_v[1] + side * e_chi[1] + normal * e_gamma[1],
        along * e_v[2] + side * e_chi[2] + normal * e_gamma[2] - G,
    )


def invert(u: Sequence[float], state: Sequence[float], airframe: AirframeParams) -> Inversion:
    """Eqs. 8–10: inputs ``(φ, L, T)`` that realise the acceleration ``u`` (``inversion.invert``).

    Same limits in the same order, with the same flags: speed envelope, flight-path
    envelope (soft, time constant ``ENVELOPE_TIME_CONSTANT_S``), bank, lift (C_L,max /
    load factor), thrust.
    """
    return invert_from_trig(u, state, axes_trig(state), airframe)


def invert_from_trig(
    u: Sequence[float], state: Sequence[float], trig: Trig, airframe: AirframeParams
) -> Inversion:
    """:func:`invert` given ``trig = axes_trig(state)``, already computed."""
    m = airframe.mass_kg
    speed, gamma, z = state[3], state[5], state[2]
    e_v, e_chi, e_gamma = _wind_axes(trig)
    a0, a1, a2 = u[0], u[1], u[2] + G  # a = u + g ẑ
    a_v = a0 * e_v[0] + a1 * e_v[1] + a2 * e_v[2]
    a_chi = a0 * e_chi[0] + a1 * e_chi[1] + a2 * e_chi[2]
    a_gamma = a0 * e_gamma[0] + a1 * e_gamma[1] + a2 * e_gamma[2]
    flags = 0
    tau = ENVELOPE_TIME_CONSTANT_S

    # Speed envelope on V̇ = a_V − g sin γ.
    g_along = G * math.sin(gamma)
    v_dot_max = (airframe.speed_max_mps - speed) / tau
    v_dot_min = (airframe.speed_min_mps - speed) / tau
    if a_v - g_along > v_dot_max:
        a_v = v_dot_max + g_along
        flags |= _SPEED_MAX
    elif a_v - g_along < v_dot_min:
        a_v = v_dot_min + g_along
        flags |= _SPEED_MIN

    # Flight-path envelope on V γ̇ = a_γ − g cos γ.
    g_normal = G * math.cos(gamma)
    gd_max = speed * (airframe.flight_path_max_rad - gamma) / tau
    gd_min = speed * (-airframe.flight_path_max_rad - gamma) / tau
    if a_gamma - g_normal > gd_max:
        a_gamma = gd_max + g_normal
        flags |= _FLIGHT_PATH
    elif a_gamma - g_normal < gd_min:
        a_gamma = gd_min + g_normal
        flags |= _FLIGHT_PATH

    # Eqs. 8–9 (atan2/hypot form), lift projected onto a clamped bank plane.
    phi = math.atan2(a_chi, a_gamma)
    lift = m * _hypot(a_chi, a_gamma)
    bank_max = airframe.bank_max_rad
    if abs(phi) > bank_max:
        phi = _clip(phi, -bank_max, bank_max)
        lift = m * max(a_chi * math.sin(phi) + a_gamma * math.cos(phi), 0.0)
        flags |= _BANK

    aero_max = dynamic_pressure(z, speed) * airframe.wing_area_m2 * airframe.cl_max
    load_max = airframe.load_factor_max * m * G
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
    thrust = _clip(thrust, 0.0, airframe.thrust_max_n)

    inputs = (phi, lift, thrust)
    # The achieved acceleration (what acceleration() gives) from the axes and drag above.
    return Inversion(inputs, flags, _acceleration(e_v, e_chi, e_gamma, inputs, drag_n, m))


# --- attitude setpoint mapping (docs/vehicle.md) ---------------------------------------------


def wrap_angle(angle: float) -> float:
    """Wrap to [−π, π)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> Quaternion:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def wind_quaternion(chi: float, gamma: float, phi: float) -> Quaternion:
    """Attitude of the wind axes in NED: yaw χ, pitch γ, roll φ (``frames.wind_quaternion``)."""
    hy, hp, hr = 0.5 * chi, 0.5 * gamma, 0.5 * phi
    q_yaw = (math.cos(hy), 0.0, 0.0, math.sin(hy))
    q_pitch = (math.cos(hp), 0.0, math.sin(hp), 0.0)
    q_roll = (math.cos(hr), math.sin(hr), 0.0, 0.0)
    return quaternion_multiply(quaternion_multiply(q_yaw, q_pitch), q_roll)


def _matrix(q: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """Rotation matrix (rows) of ``q``, normalised first (``frames.matrix_from_quaternion``)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def euler_from_quaternion(q: Sequence[float]) -> Vec3:
    """Quaternion → ZYX Euler ``(roll, pitch, yaw)``, yaw in [−π, π)."""
    r = _matrix(q)
    roll = math.atan2(r[2][1], r[2][2])
    pitch = math.asin(_clip(-r[2][0], -1.0, 1.0))
    yaw = wrap_angle(math.atan2(r[1][0], r[0][0]))
    return roll, pitch, yaw


def lift_from_aoa(
    alpha_rad: float, altitude_m: float, speed_mps: float, airframe: AirframeParams
) -> float:
    """``L = q̄ S C_Lα α`` with ``0 ≤ C_L ≤ C_L,max``."""
    cl = _clip(airframe.lift_slope_per_rad * alpha_rad, 0.0, airframe.cl_max)
    return dynamic_pressure(altitude_m, speed_mps) * airframe.wing_area_m2 * cl


def aoa_from_lift(
    lift_n: float, altitude_m: float, speed_mps: float, airframe: AirframeParams
) -> float:
    """``α = L / (q̄ S C_Lα)``, the inverse of :func:`lift_from_aoa` below ``C_L,max``."""
    qs = dynamic_pressure(altitude_m, max(speed_mps, 1.0)) * airframe.wing_area_m2
    return lift_n / (qs * airframe.lift_slope_per_rad)


def attitude_setpoint(
    state: Sequence[float], inputs: Sequence[float], airframe: AirframeParams
) -> tuple[Quaternion, float]:
    """``(φ, L, T)`` → (body quaternion, thrust fraction) for SET_ATTITUDE_TARGET:
    ``q = q(χ, γ, φ) ⊗ q_y(α)`` (``inversion.attitude_setpoint``)."""
    alpha = aoa_from_lift(inputs[1], state[2], state[3], airframe)
    q_wind = wind_quaternion(state[4], state[5], inputs[0])
    half = 0.5 * alpha
    q = quaternion_multiply(q_wind, (math.cos(half), 0.0, math.sin(half), 0.0))
    return q, _clip(inputs[2] / airframe.thrust_max_n, 0.0, 1.0)


def bank_and_aoa(q: Sequence[float], chi: float, gamma: float) -> tuple[float, float]:
    """Bank φ and angle of attack α of body attitude ``q`` relative to the wind axes (χ, γ)
    (``inversion.bank_and_aoa``; ``q`` need not be normalised).

    ``R_windᵀ R_body`` is evaluated as the matrix of the relative quaternion
    ``q_wind* ⊗ q / ‖q‖`` (same rotation, a third of the arithmetic of two matrices).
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
    """The vehicle's side of the setpoint mapping (docs/vehicle.md, "Setpoints"):
    (``q``, thrust ∈ [0, 1]) → ``(φ, L, T)`` (unclamped φ)."""
    phi, alpha = bank_and_aoa(q, state[4], state[5])
    lift = lift_from_aoa(alpha, state[2], state[3], airframe)
    return phi, lift, _clip(thrust_fraction, 0.0, 1.0) * airframe.thrust_max_n
