"""Oracle: the point-mass model (Eqs. 1–6) in numpy over ``(N, 6)`` states (atmosphere, drag, limits, RK4).

State arrays have shape ``(N, 6)`` with columns ``[x, y, z, V, χ, γ]`` (metres, m/s,
radians; x north, y east, z up — docs/reference/conventions.md). Input arrays have shape
``(N, 3)`` with columns ``[φ, L, T]`` (rad, N, N). Everything is vectorised over the
leading vehicle axis and pure: functions take state and parameters and return new arrays.
The production form is scalar, :mod:`uavlink.core.model`; tests compare the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uavlink.core.airframe import Airframe

__all__ = [
    "STATE_DIM",
    "G",
    "air_density",
    "derivative",
    "drag",
    "dynamic_pressure",
    "level_trim",
    "lift_max",
    "limit_inputs",
    "step",
    "velocity",
]

FloatArray = NDArray[np.float64]

G = 9.80665  # standard gravity, m/s²
STATE_DIM = 6
X, Y, Z, V, CHI, GAMMA = range(6)
PHI, LIFT, THRUST = range(3)

# ISA troposphere (0–11 km): T = T0 − L h, p = p0 (T/T0)^(g/(R L)), ρ = p/(R T).
_T0_K = 288.15
_P0_PA = 101325.0
_LAPSE_K_PER_M = 0.0065
_R_AIR = 287.05287
_ISA_EXPONENT = G / (_R_AIR * _LAPSE_K_PER_M)
_RHO0 = _P0_PA / (_R_AIR * _T0_K)
_MIN_SPEED_MPS = 1.0  # guards Eqs. 5–6 against division by zero far outside the envelope
_MIN_COS_GAMMA = 1e-3


def air_density(altitude_m: FloatArray | float) -> FloatArray:
    """ISA troposphere density in kg/m³; altitudes are clamped to [−1 km, 11 km].

    ``ρ = p / (R T)`` with ``T = T0 − L h`` and ``p = p0 (T/T0)^(g/(R L))``, written as the
    single power ``ρ0 (T/T0)^(g/(R L) − 1)``.
    """
    h = np.minimum(np.maximum(altitude_m, -1000.0), 11000.0)
    return np.asarray(_RHO0 * (1.0 - (_LAPSE_K_PER_M / _T0_K) * h) ** (_ISA_EXPONENT - 1.0))


def dynamic_pressure(altitude_m: FloatArray | float, speed_mps: FloatArray | float) -> FloatArray:
    """q̄ = ½ ρ(z) V², in Pa."""
    speed = np.asarray(speed_mps, dtype=np.float64)
    return np.asarray(0.5 * air_density(altitude_m) * speed * speed)


def drag(
    altitude_m: FloatArray | float,
    speed_mps: FloatArray | float,
    lift_n: FloatArray | float,
    airframe: Airframe,
) -> FloatArray:
    """Drag polar ``D = q̄ S (C_D0 + K C_L²)`` with ``C_L = L / (q̄ S)``, in N."""
    qs = dynamic_pressure(altitude_m, np.maximum(speed_mps, _MIN_SPEED_MPS)) * airframe.wing_area_m2
    lift = np.asarray(lift_n, dtype=np.float64)
    return np.asarray(qs * airframe.cd0 + airframe.induced_drag_k * lift * lift / qs)


def lift_max(
    altitude_m: FloatArray | float, speed_mps: FloatArray | float, airframe: Airframe
) -> FloatArray:
    """Largest lift the airframe can make: min(q̄ S C_L,max, n_max m g), in N."""
    aero = dynamic_pressure(altitude_m, speed_mps) * airframe.wing_area_m2 * airframe.cl_max
    return np.asarray(np.minimum(aero, airframe.load_factor_max * airframe.mass_kg * G))


def limit_inputs(state: FloatArray, inputs: FloatArray, airframe: Airframe) -> FloatArray:
    """Clamp ``[φ, L, T]`` to what the airframe can do at ``state`` (bank, C_L/load, thrust).

    Non-finite inputs become the nearest safe value (0 bank, 0 lift, 0 thrust is *not*
    safe, so NaN lift/thrust become the level-flight trim); the vehicle process relies on
    this so that a peer's NaN never reaches the integrator.
    """
    inputs = np.array(inputs, dtype=np.float64, copy=True)
    bad = ~np.isfinite(inputs)
    if bad.any():
        trim = level_trim(state, airframe)
        inputs = np.where(bad, trim, inputs)
    inputs[:, PHI] = np.clip(inputs[:, PHI], -airframe.bank_max_rad, airframe.bank_max_rad)
    inputs[:, LIFT] = np.clip(inputs[:, LIFT], 0.0, lift_max(state[:, Z], state[:, V], airframe))
    inputs[:, THRUST] = np.clip(inputs[:, THRUST], 0.0, airframe.thrust_max_n)
    return inputs


def level_trim(state: FloatArray, airframe: Airframe) -> FloatArray:
    """Inputs ``[0, m g cos γ, D + m g sin γ]`` that hold the current V, χ, γ (Eqs. 4–6 = 0)."""
    m = airframe.mass_kg
    lift = m * G * np.cos(state[:, GAMMA])
    thrust = drag(state[:, Z], state[:, V], lift, airframe) + m * G * np.sin(state[:, GAMMA])
    return np.stack(
        [np.zeros_like(lift), lift, np.clip(thrust, 0.0, airframe.thrust_max_n)], axis=1
    )


def derivative(state: FloatArray, inputs: FloatArray, airframe: Airframe) -> FloatArray:
    """Right-hand side of Eqs. 1–6 for held inputs ``[φ, L, T]``; shape ``(N, 6)``."""
    speed = np.maximum(state[:, V], _MIN_SPEED_MPS)
    chi = state[:, CHI]
    gamma = state[:, GAMMA]
    phi = inputs[:, PHI]
    lift = inputs[:, LIFT]
    thrust = inputs[:, THRUST]
    m = airframe.mass_kg
    cos_gamma = np.cos(gamma)
    sin_gamma = np.sin(gamma)
    qs = (0.5 * airframe.wing_area_m2) * air_density(state[:, Z]) * speed * speed
    drag_n = qs * airframe.cd0 + airframe.induced_drag_k * lift * lift / qs  # drag polar
    horizontal = speed * cos_gamma
    m_speed = m * speed
    out = np.empty_like(state)
    out[:, X] = horizontal * np.cos(chi)  # Eq. 1
    out[:, Y] = horizontal * np.sin(chi)  # Eq. 2
    out[:, Z] = speed * sin_gamma  # Eq. 3
    out[:, V] = (thrust - drag_n) / m - G * sin_gamma  # Eq. 4
    out[:, CHI] = lift * np.sin(phi) / (m_speed * np.maximum(cos_gamma, _MIN_COS_GAMMA))  # Eq. 5
    out[:, GAMMA] = (lift * np.cos(phi) - m * G * cos_gamma) / m_speed  # Eq. 6
    return out


def step(
    state: FloatArray,
    inputs: FloatArray,
    dt_s: float,
    airframe: Airframe,
    substeps: int = 1,
) -> FloatArray:
    """Advance ``state`` by ``dt_s`` with inputs held (zero-order hold), RK4 in ``substeps``.

    Inputs are clamped by :func:`limit_inputs` once, at the start of the interval. χ is
    wrapped to [−π, π) afterwards.

    Eqs. 1–6 are integrated in their Cartesian form: with ``v = V e_V``, Eqs. 4–6 are
    exactly ``v̇ = (T − D)/m e_V + (L/m)(sin φ e_χ + cos φ e_γ) − g ẑ`` (the derivative of
    Eqs. 1–3, docs/paper-notes.md), where the wind axes come from ``v`` itself with square roots
    instead of trigonometric functions — the latter dominated the cost. Bank is measured
    about ``e_V`` from the vertical plane, as in Eqs. 5–6; a test checks this right-hand
    side against :func:`derivative`.
    """
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    held = limit_inputs(state, inputs, airframe)
    m = airframe.mass_kg
    lift = held[:, LIFT]
    terms = _HeldTerms(
        lift_sin_over_m=lift * np.sin(held[:, PHI]) / m,
        lift_cos_over_m=lift * np.cos(held[:, PHI]) / m,
        thrust_over_m=held[:, THRUST] / m,
        induced_over_m=airframe.induced_drag_k * lift * lift / m,
        half_s=0.5 * airframe.wing_area_m2,
        cd0_over_m=airframe.cd0 / m,
    )
    h = dt_s / substeps
    s = np.empty((6, len(state)))
    s[:3] = state[:, :3].T
    s[3:] = velocity(state).T
    for _ in range(substeps):
        k1 = _cartesian_derivative(s, terms)
        k2 = _cartesian_derivative(s + (0.5 * h) * k1, terms)
        k3 = _cartesian_derivative(s + (0.5 * h) * k2, terms)
        k4 = _cartesian_derivative(s + h * k3, terms)
        s = s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    out = np.empty_like(state, dtype=np.float64)
    out[:, :3] = s[:3].T
    vx, vy, vz = s[3], s[4], s[5]
    horizontal = np.hypot(vx, vy)
    out[:, V] = np.hypot(horizontal, vz)
    out[:, CHI] = np.arctan2(vy, vx)
    out[:, GAMMA] = np.arctan2(vz, horizontal)
    return out


@dataclass(frozen=True, slots=True)
class _HeldTerms:
    """Per-interval constants of Eqs. 4–6 (held inputs divided by the mass)."""

    lift_sin_over_m: FloatArray
    lift_cos_over_m: FloatArray
    thrust_over_m: FloatArray
    induced_over_m: FloatArray
    half_s: float
    cd0_over_m: float


def _cartesian_derivative(s: FloatArray, c: _HeldTerms) -> FloatArray:
    """``[ṗ, v̇]`` ``(6, N)`` of Eqs. 1–6 in Cartesian form (see :func:`step`)."""
    vx, vy, vz = s[3], s[4], s[5]
    h2 = vx * vx + vy * vy
    horizontal = np.sqrt(h2)
    speed2 = h2 + vz * vz
    raw_speed = np.sqrt(speed2)
    speed = np.maximum(raw_speed, _MIN_SPEED_MPS)
    inv_speed = 1.0 / speed
    inv_h = 1.0 / np.maximum(horizontal, _MIN_COS_GAMMA * speed)
    # e_V = v / V;  e_χ = (−sin χ, cos χ, 0);  e_γ = (−cos χ sin γ, −sin χ sin γ, cos γ)
    cos_chi, sin_chi = vx * inv_h, vy * inv_h
    sin_gamma, cos_gamma = vz * inv_speed, horizontal * inv_speed
    qs = c.half_s * air_density(s[Z]) * speed2  # q̄ S
    along = c.thrust_over_m - qs * c.cd0_over_m - c.induced_over_m / qs  # (T − D)/m
    side = c.lift_sin_over_m
    normal = c.lift_cos_over_m
    a_v = along * inv_speed  # multiplies v (= V e_V)
    n_sin = normal * sin_gamma
    out = np.empty_like(s)
    out[:3] = s[3:]
    out[3] = a_v * vx - side * sin_chi - n_sin * cos_chi
    out[4] = a_v * vy + side * cos_chi - n_sin * sin_chi
    out[5] = a_v * vz + normal * cos_gamma - G
    return out


def velocity(state: FloatArray) -> FloatArray:
    """Inertial velocity ``(N, 3)`` from ``[V, χ, γ]`` (Eqs. 1–3)."""
    speed = state[:, V]
    chi = state[:, CHI]
    gamma = state[:, GAMMA]
    cos_gamma = np.cos(gamma)
    return np.stack(
        [speed * np.cos(chi) * cos_gamma, speed * np.sin(chi) * cos_gamma, speed * np.sin(gamma)],
        axis=1,
    )
