"""Oracle: the inversion (Eqs. 8–10) and the attitude setpoint mapping in numpy over N vehicles.

The agent turns a commanded acceleration ``u`` (Eq. 7, ``p̈ = u``) into the inputs
``[φ, L, T]`` of Eqs. 1–6, and those into a MAVLink ``SET_ATTITUDE_TARGET`` (body
quaternion + normalised thrust); the vehicle runs the mapping backwards (docs/vehicle.md,
"Setpoints").

Eqs. 8–10 are evaluated in the atan2/hypot form (docs/paper-notes.md): with ``a = u + g ẑ``,
``T = m a·e_V + D``, ``φ = atan2(a·e_χ, a·e_γ)``, ``L = m hypot(a·e_χ, a·e_γ)``. The
paper's arctan/cos form divides by ``cos φ`` and loses the sign of the lift; this form
is the same where both are defined (docs/paper-notes.md, "Eqs. 8–10"). The production form
is scalar, :mod:`uavlink.core.inversion`; tests compare the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from oracles.dynamics import (
    CHI,
    GAMMA,
    LIFT,
    PHI,
    THRUST,
    G,
    V,
    Z,
    drag,
    dynamic_pressure,
    lift_max,
)
from oracles.frames import (
    matrix_from_quaternion,
    quaternion_multiply,
    wind_axes,
    wind_quaternion,
)
from uavlink.core.airframe import Airframe
from uavlink.core.inversion import ENVELOPE_TIME_CONSTANT_S, Saturation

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
    "lift_from_aoa",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Inversion:
    """Result of :func:`invert` for N vehicles.

    ``inputs`` ``(N, 3)`` are ``[φ, L, T]`` within every limit; ``saturation`` ``(N,)`` holds
    :class:`Saturation` masks; ``achieved`` ``(N, 3)`` is the acceleration those inputs
    really give (Eq. 7), so ``|u − achieved|`` says by how much the limits cut ``u``.
    """

    inputs: FloatArray
    saturation: NDArray[np.int64]
    achieved: FloatArray


def acceleration(state: FloatArray, inputs: FloatArray, airframe: Airframe) -> FloatArray:
    """Inertial acceleration ``p̈`` ``(N, 3)`` that inputs ``[φ, L, T]`` give (Eqs. 1–6, 7)."""
    e_v, e_chi, e_gamma = wind_axes(state[:, CHI], state[:, GAMMA])
    m = airframe.mass_kg
    phi, lift, thrust = inputs[:, PHI], inputs[:, LIFT], inputs[:, THRUST]
    along = (thrust - drag(state[:, Z], state[:, V], lift, airframe)) / m
    accel = (
        along[:, None] * e_v
        + (lift / m * np.sin(phi))[:, None] * e_chi
        + (lift / m * np.cos(phi))[:, None] * e_gamma
    )
    accel[:, 2] -= G
    return accel


def invert(u: FloatArray, state: FloatArray, airframe: Airframe) -> Inversion:
    """Eqs. 8–10: inputs ``[φ, L, T]`` that realise the acceleration ``u`` ``(N, 3)``.

    Limits, in this order, each recorded in ``saturation``: the speed envelope and the
    flight-path envelope (soft, :data:`ENVELOPE_TIME_CONSTANT_S`), bank ``|φ| ≤ φ_max``
    (lift projected onto the clamped bank plane), lift ``≤ q̄ S C_L,max`` and
    ``≤ n_max m g``, thrust in ``[0, T_max]``. Without saturation ``achieved == u``.
    """
    u = np.asarray(u, dtype=np.float64)
    m = airframe.mass_kg
    speed, gamma, z = state[:, V], state[:, GAMMA], state[:, Z]
    e_v, e_chi, e_gamma = wind_axes(state[:, CHI], gamma)
    a = u.copy()
    a[:, 2] += G  # a = u + g ẑ
    a_v = np.einsum("ni,ni->n", a, e_v)
    a_chi = np.einsum("ni,ni->n", a, e_chi)
    a_gamma = np.einsum("ni,ni->n", a, e_gamma)
    flags = np.zeros(len(u), dtype=np.int64)
    tau = ENVELOPE_TIME_CONSTANT_S

    # Speed envelope on V̇ = u·e_V = a_V − g sin γ.
    g_along = G * np.sin(gamma)
    v_dot_max = (airframe.speed_max_mps - speed) / tau
    v_dot_min = (airframe.speed_min_mps - speed) / tau
    high = a_v - g_along > v_dot_max
    low = a_v - g_along < v_dot_min
    a_v = np.where(high, v_dot_max + g_along, np.where(low, v_dot_min + g_along, a_v))
    flags |= np.where(high, Saturation.SPEED_MAX, 0) | np.where(low, Saturation.SPEED_MIN, 0)

    # Flight-path envelope on V γ̇ = a_γ − g cos γ.
    g_normal = G * np.cos(gamma)
    gd_max = speed * (airframe.flight_path_max_rad - gamma) / tau
    gd_min = speed * (-airframe.flight_path_max_rad - gamma) / tau
    up = a_gamma - g_normal > gd_max
    down = a_gamma - g_normal < gd_min
    a_gamma = np.where(up, gd_max + g_normal, np.where(down, gd_min + g_normal, a_gamma))
    flags |= np.where(up | down, Saturation.FLIGHT_PATH, 0)

    # Eqs. 8–9 (atan2/hypot form).
    phi = np.arctan2(a_chi, a_gamma)
    lift = m * np.hypot(a_chi, a_gamma)
    bank = np.abs(phi) > airframe.bank_max_rad
    phi_c = np.clip(phi, -airframe.bank_max_rad, airframe.bank_max_rad)
    lift = np.where(
        bank, m * np.maximum(a_chi * np.sin(phi_c) + a_gamma * np.cos(phi_c), 0.0), lift
    )
    phi = phi_c
    flags |= np.where(bank, Saturation.BANK, 0)

    aero_max = dynamic_pressure(z, speed) * airframe.wing_area_m2 * airframe.cl_max
    load_max = airframe.load_factor_max * m * G
    l_max = lift_max(z, speed, airframe)
    over = lift > l_max
    flags |= np.where(over & (aero_max <= load_max), Saturation.LIFT_CL_MAX, 0)
    flags |= np.where(over & (aero_max > load_max), Saturation.LOAD_FACTOR, 0)
    lift = np.minimum(lift, l_max)

    # Eq. 10, with the drag of the lift actually commanded.
    thrust = m * a_v + drag(z, speed, lift, airframe)
    flags |= np.where(thrust > airframe.thrust_max_n, Saturation.THRUST_MAX, 0)
    flags |= np.where(thrust < 0.0, Saturation.THRUST_MIN, 0)
    thrust = np.clip(thrust, 0.0, airframe.thrust_max_n)

    inputs = np.stack([phi, lift, thrust], axis=1)
    return Inversion(
        inputs=inputs, saturation=flags, achieved=acceleration(state, inputs, airframe)
    )


def lift_from_aoa(
    alpha_rad: FloatArray, altitude_m: FloatArray, speed_mps: FloatArray, airframe: Airframe
) -> FloatArray:
    """``L = q̄ S C_Lα α`` with ``0 ≤ C_L ≤ C_L,max`` (the model has no negative lift)."""
    cl = np.clip(airframe.lift_slope_per_rad * np.asarray(alpha_rad), 0.0, airframe.cl_max)
    return np.asarray(dynamic_pressure(altitude_m, speed_mps) * airframe.wing_area_m2 * cl)


def aoa_from_lift(
    lift_n: FloatArray, altitude_m: FloatArray, speed_mps: FloatArray, airframe: Airframe
) -> FloatArray:
    """``α = L / (q̄ S C_Lα)``, the inverse of :func:`lift_from_aoa` below ``C_L,max``."""
    qs = dynamic_pressure(altitude_m, np.maximum(speed_mps, 1.0)) * airframe.wing_area_m2
    return np.asarray(np.asarray(lift_n) / (qs * airframe.lift_slope_per_rad))


def attitude_setpoint(
    state: FloatArray, inputs: FloatArray, airframe: Airframe
) -> tuple[FloatArray, FloatArray]:
    """``[φ, L, T]`` → (body quaternion ``(N, 4)``, thrust fraction ``(N,)``) for SET_ATTITUDE_TARGET.

    The body attitude is the wind attitude (yaw χ, pitch γ, bank φ) pitched up by the
    angle of attack that makes the lift: ``q = q(χ, γ, φ) ⊗ q_y(α)`` (zero sideslip).
    """
    alpha = aoa_from_lift(inputs[:, LIFT], state[:, Z], state[:, V], airframe)
    q_wind = wind_quaternion(state[:, CHI], state[:, GAMMA], inputs[:, PHI])
    half = 0.5 * alpha
    q_alpha = np.stack(
        [np.cos(half), np.zeros_like(half), np.sin(half), np.zeros_like(half)], axis=1
    )
    thrust = np.clip(inputs[:, THRUST] / airframe.thrust_max_n, 0.0, 1.0)
    return quaternion_multiply(q_wind, q_alpha), thrust


def bank_and_aoa(
    q: FloatArray, chi: FloatArray, gamma: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Bank φ and angle of attack α of body attitude ``q`` relative to the wind axes (χ, γ).

    ``R_wind(χ, γ, 0)ᵀ R(q) = R_x(φ) R_y(α)`` exactly for attitudes built by
    :func:`attitude_setpoint`; for any other attitude this is its least-squares reading
    (the sideslip part is ignored). ``q`` need not be normalised.
    """
    r_body = matrix_from_quaternion(q)
    r_wind = matrix_from_quaternion(wind_quaternion(chi, gamma, np.zeros_like(chi)))
    rel = np.einsum("nji,njk->nik", r_wind, r_body)  # R_windᵀ R_body
    phi = np.arctan2(rel[:, 2, 1], rel[:, 1, 1])
    alpha = np.arctan2(rel[:, 0, 2], rel[:, 0, 0])
    return phi, alpha


def inputs_from_attitude_setpoint(
    state: FloatArray, q: FloatArray, thrust_fraction: FloatArray, airframe: Airframe
) -> FloatArray:
    """The vehicle's side of the setpoint mapping (docs/vehicle.md, "Setpoints"):
    (``q``, thrust ∈ [0, 1]) → ``[φ, L, T]`` (unclamped φ)."""
    phi, alpha = bank_and_aoa(q, state[:, CHI], state[:, GAMMA])
    lift = lift_from_aoa(alpha, state[:, Z], state[:, V], airframe)
    thrust = (
        np.clip(np.asarray(thrust_fraction, dtype=np.float64), 0.0, 1.0) * airframe.thrust_max_n
    )
    return np.stack([phi, lift, thrust], axis=1)
