"""The core's scalar maths (uavlink.core.model, inversion, frames) against the numpy oracles.

Random states, inputs and accelerations over (and beyond) the flight envelope, both airframe
presets: every function must agree with its ``(N, …)`` oracle (tests/oracles) at N = 1 to
~1e-9 relative, and the inversion must report the same saturation flags.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from oracles import dynamics, frames, inversion

from uavlink.core import frames as core_frames
from uavlink.core import inversion as core_inversion
from uavlink.core import model
from uavlink.core.airframe import Airframe, airframe_presets
from uavlink.core.model import G

REL = 1e-9
PRESETS = airframe_presets()

airframes = st.sampled_from(sorted(PRESETS)).map(PRESETS.__getitem__)
# Beyond the envelope on purpose: altitude clamps of the ISA model, the 1 m/s speed guard,
# near-vertical flight paths, χ across ±π.
states = st.tuples(
    st.floats(-2e4, 2e4),
    st.floats(-2e4, 2e4),
    st.floats(-2000.0, 13000.0),
    st.floats(0.2, 400.0),
    st.floats(-math.pi, math.pi),
    st.floats(-1.5, 1.5),
)
# Inputs as fractions of the airframe's scales (bank in rad, lift in m g, thrust in T_max).
input_fractions = st.tuples(st.floats(-3.0, 3.0), st.floats(-0.5, 8.0), st.floats(-0.5, 1.5))
accels = st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0), st.floats(-40.0, 40.0))


def _inputs(fractions: tuple[float, float, float], af: Airframe) -> tuple[float, float, float]:
    phi, lift, thrust = fractions
    return phi, lift * af.mass_kg * G, thrust * af.thrust_max_n


def _close(a: float, b: float, scale: float = 1.0, rel: float = REL) -> bool:
    return abs(a - b) <= rel * max(abs(a), abs(b), scale)


def _angle_close(a: float, b: float, tol: float = REL) -> bool:
    return abs(math.remainder(a - b, 2.0 * math.pi)) <= tol


def _state_close(a: tuple[float, ...], b: np.ndarray) -> bool:
    return (
        all(_close(a[i], float(b[i])) for i in range(4))
        and _angle_close(a[4], float(b[4]))
        and _angle_close(a[5], float(b[5]))
    )


@settings(max_examples=300, deadline=None)
@given(
    af=airframes,
    state=states,
    fractions=input_fractions,
    dt=st.floats(1e-3, 0.1),
    substeps=st.integers(1, 4),
)
def test_step_matches_vectorised(
    af: Airframe, state: tuple, fractions: tuple, dt: float, substeps: int
) -> None:
    inputs = _inputs(fractions, af)
    expected = dynamics.step(np.array([state]), np.array([inputs]), dt, af, substeps)[0]
    got = model.step(state, inputs, dt, af, substeps)
    assert len(got) == 6
    assert _state_close(got, expected), (got, expected)


@settings(max_examples=200, deadline=None)
@given(
    af=airframes,
    state=states,
    fractions=input_fractions,
    bad=st.lists(st.sampled_from([math.nan, math.inf, -math.inf, None]), min_size=3, max_size=3),
)
def test_limit_inputs_matches_including_non_finite(
    af: Airframe, state: tuple, fractions: tuple, bad: list
) -> None:
    inputs = tuple(v if b is None else b for v, b in zip(_inputs(fractions, af), bad, strict=True))
    expected = dynamics.limit_inputs(np.array([state]), np.array([inputs]), af)[0]
    got = model.limit_inputs(state, inputs, af)
    assert all(math.isfinite(v) for v in got)
    scales = (1.0, af.mass_kg * G, af.thrust_max_n)
    assert all(_close(g, float(e), s) for g, e, s in zip(got, expected, scales, strict=True))


@settings(max_examples=200, deadline=None)
@given(af=airframes, state=states, fractions=input_fractions)
def test_derivative_trim_velocity_drag_match(af: Airframe, state: tuple, fractions: tuple) -> None:
    inputs = _inputs(fractions, af)
    s, i = np.array([state]), np.array([inputs])
    d_expected = dynamics.derivative(s, i, af)[0]
    d_got = model.derivative(state, inputs, af)
    scales = (1.0, 1.0, 1.0, 1.0, 1e-3, 1e-3)
    assert all(_close(g, float(e), c) for g, e, c in zip(d_got, d_expected, scales, strict=True))
    trim = dynamics.level_trim(s, af)[0]
    assert all(
        _close(g, float(e), af.mass_kg * G)
        for g, e in zip(model.level_trim(state, af), trim, strict=True)
    )
    v = dynamics.velocity(s)[0]
    assert all(_close(g, float(e), state[3]) for g, e in zip(model.velocity(state), v, strict=True))
    z, speed, lift = state[2], state[3], inputs[1]
    assert _close(model.air_density(z), float(dynamics.air_density(z)))
    assert _close(model.drag(z, speed, lift, af), float(dynamics.drag(z, speed, lift, af)))
    assert _close(model.lift_max(z, speed, af), float(dynamics.lift_max(z, speed, af)))


@settings(max_examples=500, deadline=None)
@given(af=airframes, state=states, u=accels)
def test_invert_matches_vectorised_with_same_flags(af: Airframe, state: tuple, u: tuple) -> None:
    # Keep away from a ≈ 0 in the wind plane, where φ = atan2(a_χ, a_γ) is undefined.
    axes = frames.wind_axes(np.array([state[4]]), np.array([state[5]]))
    e_chi, e_gamma = axes[1][0], axes[2][0]
    a = np.array(u) + np.array([0.0, 0.0, G])
    a_chi, a_gamma = float(a @ e_chi), float(a @ e_gamma)
    assume(math.hypot(a_chi, a_gamma) > 1e-6)
    # Nor where a points straight down the wind plane's −e_γ: φ = ±π there, the sign of
    # a zero a_χ picks the side, and the two computations may round it to −0.0 and +0.0
    # (hypothesis found u = (0, 0, −10) with γ = 1 rad: φ clipped to +bank_max and −bank_max).
    assume(abs(a_chi) > 1e-9 or a_gamma > 0.0)
    expected = inversion.invert(np.array([u]), np.array([state]), af)
    got = core_inversion.invert(u, state, af)
    assert got.saturation == int(expected.saturation[0]), (
        inversion.Saturation.names(got.saturation),
        inversion.Saturation.names(int(expected.saturation[0])),
    )
    phi, lift, thrust = got.inputs
    e_phi, e_lift, e_thrust = (float(v) for v in expected.inputs[0])
    assert _angle_close(phi, e_phi)
    assert _close(lift, e_lift, af.mass_kg * G)
    assert _close(thrust, e_thrust, af.thrust_max_n)
    assert all(
        _close(g, float(e), G) for g, e in zip(got.achieved, expected.achieved[0], strict=True)
    )


@settings(max_examples=200, deadline=None)
@given(af=airframes, state=states, fractions=input_fractions)
def test_attitude_setpoint_and_back_match(af: Airframe, state: tuple, fractions: tuple) -> None:
    inputs = _inputs(fractions, af)
    s = np.array([state])
    q_expected, thrust_expected = inversion.attitude_setpoint(s, np.array([inputs]), af)
    q, thrust = core_inversion.attitude_setpoint(state, inputs, af)
    assert all(_close(g, float(e)) for g, e in zip(q, q_expected[0], strict=True))
    assert _close(thrust, float(thrust_expected[0]))
    # ... and the vehicle's side, from that quaternion.
    back_expected = inversion.inputs_from_attitude_setpoint(s, q_expected, np.array([thrust]), af)
    back_expected = back_expected[0]
    back = core_inversion.inputs_from_attitude_setpoint(state, q, thrust, af)
    assert _angle_close(back[0], float(back_expected[0]), 1e-8)
    assert _close(back[1], float(back_expected[1]), af.mass_kg * G, 1e-8)
    assert _close(back[2], float(back_expected[2]), af.thrust_max_n)


quaternions = st.tuples(
    st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)
).filter(lambda q: 0.3 < math.sqrt(sum(c * c for c in q)) < 3.0)


@settings(max_examples=300, deadline=None)
@given(q=quaternions, chi=st.floats(-math.pi, math.pi), gamma=st.floats(-1.5, 1.5))
def test_bank_and_aoa_and_euler_match_for_any_quaternion(
    q: tuple, chi: float, gamma: float
) -> None:
    """Any (non-normalised) attitude, not only the ones attitude_setpoint builds."""
    r_body = frames.matrix_from_quaternion(np.array([q]))[0]
    r_wind = frames.matrix_from_quaternion(
        frames.wind_quaternion(np.array([chi]), np.array([gamma]), np.zeros(1))
    )[0]
    rel = r_wind.T @ r_body
    assume(math.hypot(rel[2, 1], rel[1, 1]) > 1e-6 and math.hypot(rel[0, 2], rel[0, 0]) > 1e-6)
    phi_e, alpha_e = inversion.bank_and_aoa(np.array([q]), np.array([chi]), np.array([gamma]))
    phi, alpha = core_inversion.bank_and_aoa(q, chi, gamma)
    assert _angle_close(phi, float(phi_e[0]), 1e-8)
    assert _angle_close(alpha, float(alpha_e[0]), 1e-8)
    roll_e, pitch_e, yaw_e = frames.euler_from_quaternion(np.array([q]))
    roll, pitch, yaw = core_frames.euler_from_quaternion(q)
    assume(abs(float(pitch_e[0])) < 1.5)  # roll and yaw are undefined at gimbal lock
    assert _angle_close(roll, float(roll_e[0]), 1e-8)
    assert _angle_close(pitch, float(pitch_e[0]), 1e-8)
    assert _angle_close(yaw, float(yaw_e[0]), 1e-8)
    assert -math.pi <= yaw < math.pi


def test_wrap_and_wind_quaternion_match() -> None:
    angles = np.linspace(-10.0, 10.0, 101)
    for a in angles:
        assert _close(core_frames.wrap_angle(float(a)), float(frames.wrap_angle(a)))
    chi, gamma, phi = 2.5, -0.4, 0.9
    expected = frames.wind_quaternion(np.array([chi]), np.array([gamma]), np.array([phi]))[0]
    got = core_frames.wind_quaternion(chi, gamma, phi)
    assert all(_close(g, float(e)) for g, e in zip(got, expected, strict=True))


def test_step_rejects_zero_substeps() -> None:
    with pytest.raises(ValueError, match="substeps"):
        model.step(
            (0.0, 0.0, 3000.0, 120.0, 0.0, 0.0), (0.0, 4900.0, 1000.0), 0.02, PRESETS["default"], 0
        )


def test_step_flies_a_coordinated_turn() -> None:
    """Independent of the oracles: the bank for L = m g / cos φ gives χ̇ = g tan φ / V."""
    af = PRESETS["default"]
    phi = math.radians(30)
    state: tuple[float, ...] = (0.0, 0.0, 3000.0, 120.0, 0.0, 0.0)
    lift = af.mass_kg * G / math.cos(phi)
    thrust = model.drag(3000.0, 120.0, lift, af)
    for _ in range(500):  # 10 s
        state = model.step(state, (phi, lift, thrust), 0.02, af, 2)
    assert state[4] == pytest.approx(10.0 * G * math.tan(phi) / 120.0, rel=1e-3)
    assert state[3] == pytest.approx(120.0, abs=1e-3)
    assert state[2] == pytest.approx(3000.0, abs=1e-2)
