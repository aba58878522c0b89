"""Eqs. 8–10 against the forward model, saturation reporting, and the attitude mapping.

Through the numpy oracles (tests/oracles), which tests/unit/test_core_vs_oracles.py holds the
production scalar inversion to."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from maths_helpers import random_states
from oracles.dynamics import CHI, GAMMA, G, V, derivative, drag
from oracles.frames import euler_from_quaternion, quaternion_from_euler
from oracles.inversion import (
    acceleration,
    attitude_setpoint,
    bank_and_aoa,
    inputs_from_attitude_setpoint,
    invert,
)

from uavlink.core.airframe import load_airframe
from uavlink.core.inversion import Saturation

AF = load_airframe()

states = st.tuples(
    st.floats(-5e3, 5e3),
    st.floats(-5e3, 5e3),
    st.floats(1500.0, 5000.0),
    st.floats(100.0, 170.0),
    st.floats(-math.pi, math.pi),
    st.floats(-0.3, 0.3),
)
accels = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))


def _p_ddot_from_state_rates(state: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Differentiate Eqs. 1–3 by the chain rule using Eqs. 4–6 (independent of wind_axes)."""
    rates = derivative(state, inputs, AF)
    v, chi, gam = state[:, V], state[:, CHI], state[:, GAMMA]
    vd, chid, gamd = rates[:, V], rates[:, CHI], rates[:, GAMMA]
    cc, sc, cg, sg = np.cos(chi), np.sin(chi), np.cos(gam), np.sin(gam)
    return np.column_stack([
        vd * cc * cg - v * sc * cg * chid - v * cc * sg * gamd,
        vd * sc * cg + v * cc * cg * chid - v * sc * sg * gamd,
        vd * sg + v * cg * gamd,
    ])  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(state=states, u=accels)
def test_forward_of_inverse_is_identity_without_saturation(state: tuple, u: tuple) -> None:
    """Eq. 7: p̈ = u exactly when no limit binds (docs/reference/model.md)."""
    s = np.array([state])
    cmd = np.array([u])
    # Only thrust can bind for |u| ≤ 3 m/s² here (steep descents need T < 0): skip those.
    _, _, _, v, chi, gam = state
    e_v = np.array([math.cos(chi) * math.cos(gam), math.sin(chi) * math.cos(gam), math.sin(gam)])
    a_v = float(cmd[0] @ e_v) + G * math.sin(gam)
    lift_guess = AF.mass_kg * G * 1.5  # induced drag bound for |u| ≤ 3 m/s²
    assume(0.0 < AF.mass_kg * a_v < AF.thrust_max_n - float(drag(state[2], v, lift_guess, AF)))
    inv = invert(cmd, s, AF)
    assert inv.saturation[0] == 0
    np.testing.assert_allclose(_p_ddot_from_state_rates(s, inv.inputs), cmd, atol=1e-9)
    np.testing.assert_allclose(inv.achieved, cmd, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(state=states, u=st.tuples(st.floats(-400, 400), st.floats(-400, 400), st.floats(-400, 400)))
def test_saturated_inputs_are_within_limits_and_flagged(state: tuple, u: tuple) -> None:
    s = np.array([state])
    cmd = np.array([u])
    inv = invert(cmd, s, AF)
    phi, lift, thrust = inv.inputs[0]
    assert abs(phi) <= AF.bank_max_rad + 1e-12
    assert 0.0 <= lift <= AF.load_factor_max * AF.mass_kg * G + 1e-6
    assert 0.0 <= thrust <= AF.thrust_max_n
    # the achieved acceleration is what the (clamped) inputs really give
    np.testing.assert_allclose(inv.achieved, _p_ddot_from_state_rates(s, inv.inputs), atol=1e-8)
    if np.linalg.norm(inv.achieved - cmd) > 1e-6:
        assert inv.saturation[0] != 0, "u was cut but no limit reported"


def test_each_limit_is_reported_by_name() -> None:
    s = np.array([[0.0, 0.0, 3000.0, 150.0, 0.0, 0.0]])
    east = np.array([[0.0, 400.0, 0.0]])  # hard right: bank and load factor
    flags = Saturation(int(invert(east, s, AF).saturation[0]))
    assert Saturation.LOAD_FACTOR in flags
    fwd = np.array([[30.0, 0.0, 0.0]])
    assert Saturation.THRUST_MAX in Saturation(int(invert(fwd, s, AF).saturation[0]))
    back = np.array([[-60.0, 0.0, 0.0]])
    assert Saturation.THRUST_MIN in Saturation(int(invert(back, s, AF).saturation[0]))
    down = np.array([[0.0, 0.0, -30.0]])  # needs negative lift: bank past the limit
    assert Saturation.BANK in Saturation(int(invert(down, s, AF).saturation[0]))
    fast = np.array([[0.0, 0.0, 3000.0, AF.speed_max_mps - 0.5, 0.0, 0.0]])
    assert Saturation.SPEED_MAX in Saturation(
        int(invert(np.array([[3.0, 0, 0]]), fast, AF).saturation[0])
    )
    slow_high = np.array([[0.0, 0.0, 3000.0, 60.0, 0.0, 0.0]])  # C_L,max binds before n_max
    assert Saturation.LIFT_CL_MAX in Saturation(int(invert(east, slow_high, AF).saturation[0]))
    assert Saturation.names(int(Saturation.BANK | Saturation.THRUST_MAX)) == ["thrust_max", "bank"]


@settings(max_examples=300, deadline=None)
@given(
    chi=st.floats(-math.pi, math.pi),
    gamma=st.floats(-0.5, 0.5),
    phi=st.floats(-1.2, 1.2),
    alpha=st.floats(-0.2, 0.25),
)
def test_quaternion_round_trip_bank_and_aoa(
    chi: float, gamma: float, phi: float, alpha: float
) -> None:
    """(χ, γ, φ, α) → body quaternion → (φ, α) relative to the wind axes, exactly."""
    from oracles.frames import quaternion_multiply, wind_quaternion

    q = quaternion_multiply(
        wind_quaternion(np.array([chi]), np.array([gamma]), np.array([phi])),
        np.array([[math.cos(alpha / 2), 0.0, math.sin(alpha / 2), 0.0]]),
    )
    phi_back, alpha_back = bank_and_aoa(q, np.array([chi]), np.array([gamma]))
    assert phi_back[0] == pytest.approx(phi, abs=1e-9)
    assert alpha_back[0] == pytest.approx(alpha, abs=1e-9)
    # a scaled (non-unit) quaternion means the same attitude
    phi_s, alpha_s = bank_and_aoa(3.0 * q, np.array([chi]), np.array([gamma]))
    assert phi_s[0] == pytest.approx(phi, abs=1e-9)
    assert alpha_s[0] == pytest.approx(alpha, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(state=states, u=accels)
def test_setpoint_mapping_round_trip(state: tuple, u: tuple) -> None:
    """Agent side (inputs → q, thrust) then vehicle side (q, thrust → inputs) is the identity."""
    s = np.array([state])
    inputs = invert(np.array([u]), s, AF).inputs
    q, thrust = attitude_setpoint(s, inputs, AF)
    assert np.linalg.norm(q[0]) == pytest.approx(1.0)
    back = inputs_from_attitude_setpoint(s, q, thrust, AF)
    np.testing.assert_allclose(back, inputs, rtol=1e-9, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(roll=st.floats(-3.1, 3.1), pitch=st.floats(-1.5, 1.5), yaw=st.floats(-3.1, 3.1))
def test_euler_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quaternion_from_euler(np.array([roll]), np.array([pitch]), np.array([yaw]))
    r, p, y = euler_from_quaternion(q)
    assert r[0] == pytest.approx(roll, abs=1e-9)
    assert p[0] == pytest.approx(pitch, abs=1e-9)
    assert math.remainder(y[0] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_attitude_reports_bank_as_roll_and_heading_as_yaw() -> None:
    """With zero sideslip and level flight, body roll = φ and yaw = χ; pitch = γ + α."""
    s = np.array([[0.0, 0.0, 3000.0, 150.0, 0.7, 0.0]])
    inputs = np.array([[0.0, AF.mass_kg * G, 1000.0]])
    q, _ = attitude_setpoint(s, inputs, AF)
    roll, pitch, yaw = euler_from_quaternion(q)
    assert roll[0] == pytest.approx(0.0, abs=1e-12)
    assert yaw[0] == pytest.approx(0.7)
    assert pitch[0] > 0  # nose up by the angle of attack


def test_inversion_is_batched_like_one_by_one() -> None:
    rng = np.random.default_rng(5)
    n = 32
    s = random_states(rng, n)
    u = rng.normal(0, 30, (n, 3))
    batched = invert(u, s, AF)
    for i in range(n):
        one = invert(u[i : i + 1], s[i : i + 1], AF)
        np.testing.assert_array_equal(one.inputs[0], batched.inputs[i])
        assert one.saturation[0] == batched.saturation[i]
    np.testing.assert_allclose(acceleration(s, batched.inputs, AF), batched.achieved)
