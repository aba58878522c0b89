"""The point-mass model (Eqs. 1–6) against independent computations.

These check the equations through the numpy oracle (tests/oracles/dynamics.py), which
tests/unit/test_core_vs_oracles.py holds the production scalar model to."""

from __future__ import annotations

import math

import numpy as np
import pytest
from maths_helpers import random_states
from oracles.dynamics import G, air_density, derivative, drag, level_trim, limit_inputs, step

from uavlink.core.airframe import airframe_presets, load_airframe

AF = load_airframe()


def test_isa_density_matches_standard_table() -> None:
    # ISA table values (kg/m³) at 0, 1, 3, 5 and 11 km.
    for h, rho in [(0, 1.2250), (1000, 1.1117), (3000, 0.9093), (5000, 0.7364), (11000, 0.3639)]:
        assert air_density(float(h)) == pytest.approx(rho, rel=2e-3)


def test_trim_thrust_is_the_drag_polar_and_holds_the_state() -> None:
    state = np.array([[0.0, 0.0, 3000.0, 130.0, 0.3, 0.0]])
    trim = level_trim(state, AF)
    rho = air_density(3000.0)
    qbar = 0.5 * rho * 130.0**2
    cl = AF.mass_kg * G / (qbar * AF.wing_area_m2)
    expected_drag = qbar * AF.wing_area_m2 * (AF.cd0 + AF.induced_drag_k * cl**2)
    assert trim[0, 1] == pytest.approx(AF.mass_kg * G)
    assert trim[0, 2] == pytest.approx(expected_drag, rel=1e-12)
    rates = derivative(state, trim, AF)
    np.testing.assert_allclose(rates[0, 3:], 0.0, atol=1e-9)  # V, χ, γ constant


@pytest.mark.parametrize("bank_deg", [15.0, 30.0, 45.0, 60.0])
@pytest.mark.parametrize("speed", [100.0, 160.0])
def test_coordinated_turn_radius(bank_deg: float, speed: float) -> None:
    """Level turn with L cos φ = m g: radius from the flown track equals V² / (g tan φ)."""
    phi = math.radians(bank_deg)
    state = np.array([[0.0, 0.0, 3000.0, speed, 0.0, 0.0]])
    lift = AF.mass_kg * G / math.cos(phi)
    thrust = drag(3000.0, speed, lift, AF)
    inputs = np.array([[phi, float(lift), float(thrust)]])
    expected = speed**2 / (G * math.tan(phi))
    track = [state[0, :3]]
    dt = 0.02
    for _ in range(int(0.5 * math.pi * expected / speed / dt)):  # a quarter turn
        state = step(state, inputs, dt, AF, substeps=2)
        track.append(state[0, :3])
    pts = np.array(track)
    # Fit a circle to the horizontal track (algebraic least squares).
    x, y = pts[:, 0], pts[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    b = x**2 + y**2
    cx2, cy2, c = np.linalg.lstsq(a, b, rcond=None)[0]
    cx, cy = cx2 / 2, cy2 / 2
    radius = math.sqrt(c + cx**2 + cy**2)
    assert radius == pytest.approx(expected, rel=1e-5)
    assert cy > 0  # positive bank turns right: the centre lies east of a northbound start
    assert np.ptp(pts[:, 2]) < 1e-6 * expected  # level
    assert state[0, 3] == pytest.approx(speed, rel=1e-9)


def test_positive_bank_turns_right() -> None:
    state = np.array([[0.0, 0.0, 3000.0, 120.0, 0.0, 0.0]])
    inputs = np.array([[0.4, AF.mass_kg * G / math.cos(0.4), 2000.0]])
    assert derivative(state, inputs, AF)[0, 4] > 0


def test_limits_clamp_inputs_and_replace_non_finite() -> None:
    state = np.array([[0.0, 0.0, 3000.0, 120.0, 0.0, 0.0]] * 3)
    raw = np.array([[3.0, 1e9, 1e9], [-3.0, -5.0, -5.0], [np.nan, np.inf, np.nan]])
    out = limit_inputs(state, raw, AF)
    assert out[0, 0] == pytest.approx(AF.bank_max_rad)
    assert out[0, 1] == pytest.approx(min(AF.load_factor_max * AF.mass_kg * G, out[0, 1]))
    assert out[0, 1] <= AF.load_factor_max * AF.mass_kg * G + 1e-9
    assert out[0, 2] == AF.thrust_max_n
    assert out[1, 0] == pytest.approx(-AF.bank_max_rad)
    assert out[1, 1] == 0.0
    assert out[1, 2] == 0.0
    assert np.isfinite(out[2]).all()
    trim = level_trim(state[:1], AF)[0]
    assert out[2, 0] == 0.0
    assert out[2, 2] == pytest.approx(trim[2])


def test_default_airframe_flies_the_papers_envelope_with_margin() -> None:
    """100–160 m/s at 3000 m: trim thrust well below T_max, C_L well below C_L,max."""
    for speed in (100.0, 160.0):
        state = np.array([[0.0, 0.0, 3000.0, speed, 0.0, 0.0]])
        trim = level_trim(state, AF)
        qbar = 0.5 * air_density(3000.0) * speed**2
        assert trim[0, 2] < 0.5 * AF.thrust_max_n
        assert trim[0, 1] / (qbar * AF.wing_area_m2) < 0.3 * AF.cl_max
        # and it can still pull a 3 g turn at the slow end
        assert qbar * AF.wing_area_m2 * AF.cl_max > 3 * AF.mass_kg * G
    assert AF.speed_min_mps < 100.0
    assert AF.speed_max_mps > 160.0


def test_airframe_rejects_impossible_parameters() -> None:
    with pytest.raises(ValueError, match="mass_kg"):
        AF.replace(mass_kg=-1.0)
    with pytest.raises(ValueError, match="speed_min_mps"):
        AF.replace(speed_min_mps=300.0)
    with pytest.raises(ValueError, match="bank_max_rad"):
        AF.replace(bank_max_rad=math.pi / 2)


@pytest.mark.parametrize("name", sorted(airframe_presets()))
def test_airframe_preset_can_fly_its_own_envelope(name: str) -> None:
    """Every shipped preset is flyable as declared: level flight trims within the
    airframe's own limits at every speed of its envelope (low altitude), its 1 g stall
    speed is below ``speed_min_mps``, and at mid-envelope cruise it holds a level turn at
    ``bank_max_rad`` at 0 and 3000 m."""
    af = airframe_presets()[name]
    for altitude in (0.0, 1000.0):
        speeds = np.linspace(af.speed_min_mps, af.speed_max_mps, 25)
        state = np.column_stack(
            [np.zeros(25), np.zeros(25), np.full(25, altitude), speeds, np.zeros(25), np.zeros(25)]
        )
        trim = level_trim(state, af)
        np.testing.assert_array_equal(limit_inputs(state, trim, af), trim)  # no limit binds
        assert (trim[:, 2] < af.thrust_max_n).all(), trim[:, 2]
        rates = derivative(state, trim, af)
        np.testing.assert_allclose(rates[:, 3:], 0.0, atol=1e-9)  # V, χ, γ held
        stall = math.sqrt(
            2 * af.mass_kg * G / (air_density(altitude) * af.wing_area_m2 * af.cl_max)
        )
        assert stall < af.speed_min_mps, (altitude, stall)
    cruise = 0.5 * (af.speed_min_mps + af.speed_max_mps)
    phi = af.bank_max_rad
    assert 1 / math.cos(phi) <= af.load_factor_max  # the bank limit is a sustainable turn
    for altitude in (0.0, 3000.0):
        state = np.array([[0.0, 0.0, altitude, cruise, 0.0, 0.0]])
        lift = af.mass_kg * G / math.cos(phi)
        turn = np.array([[phi, lift, float(drag(altitude, cruise, lift, af))]])
        np.testing.assert_allclose(limit_inputs(state, turn, af), turn, rtol=1e-12)
        rates = derivative(state, turn, af)
        np.testing.assert_allclose(rates[0, [3, 5]], 0.0, atol=1e-9)  # level, at constant V
        assert rates[0, 4] == pytest.approx(G * math.tan(phi) / cruise)  # turning at φ_max


def test_step_is_batched_like_one_by_one() -> None:
    rng = np.random.default_rng(3)
    n = 16
    state = random_states(rng, n)
    inputs = np.column_stack(
        [rng.uniform(-1, 1, n), rng.uniform(2e3, 1e4, n), rng.uniform(0, 5e3, n)]
    )
    batched = step(state, inputs, 0.02, AF, substeps=3)
    single = np.vstack(
        [step(state[i : i + 1], inputs[i : i + 1], 0.02, AF, substeps=3) for i in range(n)]
    )
    np.testing.assert_array_equal(batched, single)


def test_cartesian_integrator_matches_rk4_of_eqs_1_to_6() -> None:
    """step() integrates Eqs. 1–6 in Cartesian form; RK4 on the angle form agrees."""
    rng = np.random.default_rng(11)
    n = 20
    state = random_states(rng, n, gamma_max=0.3)
    inputs = np.column_stack(
        [rng.uniform(-1, 1, n), rng.uniform(2e3, 1.5e4, n), rng.uniform(0, 5e3, n)]
    )
    held = limit_inputs(state, inputs, AF)
    h = 0.01
    s = state.copy()
    for _ in range(2):  # reference: classic RK4 on [x, y, z, V, χ, γ]
        k1 = derivative(s, held, AF)
        k2 = derivative(s + 0.5 * h * k1, held, AF)
        k3 = derivative(s + 0.5 * h * k2, held, AF)
        k4 = derivative(s + h * k3, held, AF)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    out = step(state, inputs, 0.02, AF, substeps=2)
    np.testing.assert_allclose(out[:, :4], s[:, :4], rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(np.cos(out[:, 4] - s[:, 4]), 1.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 5], s[:, 5], atol=1e-9)
