"""The delay margin (uavlink/analysis/margin.py) on systems whose τ* is known in closed
form, and the linearised law against Eq. 23's error dynamics written out by hand."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavlink.analysis.margin import characteristic_roots, delay_margin, formation_loop
from uavlink.scenario import load_scenario


def _scalar(a: float, b: float):  # ẋ = −a x(t) − b x(t − τ)
    return lambda tau: (np.array([[-a]]), np.array([[-b]]))


@settings(max_examples=15, deadline=None)
@given(st.floats(0.2, 5.0))
def test_pure_delay_has_the_textbook_margin(a: float) -> None:
    """ẋ = −a x(t − τ): stable exactly for τ < π/(2a), crossing at ω = a."""
    m = delay_margin(_scalar(0.0, a), tau_max=2.0 / a + 0.5, step=0.1 / a, tol=1e-7)
    assert m.tau_s == pytest.approx(math.pi / (2 * a), rel=1e-5)
    assert m.omega_rad_s == pytest.approx(a, rel=1e-5)
    assert m.residual < 1e-5
    assert m.unstable[0][1] == math.inf  # it never comes back


@settings(max_examples=15, deadline=None)
@given(st.floats(0.1, 3.0), st.floats(1.1, 4.0))
def test_delayed_feedback_with_damping_crosses_where_the_formula_says(
    a: float, ratio: float
) -> None:
    """ẋ = −a x − b x(t − τ), b > a: τ* = arccos(−a/b)/√(b² − a²), ω = √(b² − a²)."""
    b = a * ratio
    omega = math.sqrt(b * b - a * a)
    expected = math.acos(-a / b) / omega
    m = delay_margin(_scalar(a, b), tau_max=expected * 1.5, step=expected / 20, tol=1e-7)
    assert m.tau_s == pytest.approx(expected, rel=1e-5)
    assert m.omega_rad_s == pytest.approx(omega, rel=1e-5)


def test_dominant_damping_is_stable_for_every_delay() -> None:
    assert delay_margin(_scalar(2.0, 1.5), tau_max=10.0, step=0.25).tau_s == math.inf


def test_delayed_oscillator_roots_satisfy_the_characteristic_equation() -> None:
    """A 2-state system (a delayed spring-damper): each root returned is a root."""
    b0 = np.array([[0.0, 1.0], [-1.0, -0.4]])
    b1 = np.array([[0.0, 0.0], [-0.5, -0.3]])
    for s in characteristic_roots(b0, b1, 1.3, count=4):
        m = s * np.eye(2) - b0 - b1 * np.exp(-s * 1.3)
        assert abs(np.linalg.det(m)) < 1e-9
    no_delay = characteristic_roots(b0, np.zeros((2, 2)), 1.3, count=2)
    np.testing.assert_allclose(
        sorted(no_delay, key=lambda z: z.imag),
        sorted(np.linalg.eigvals(b0), key=lambda z: z.imag),
        atol=1e-9,
    )


def _eq23_only(compensation: str = "reference"):
    sc = load_scenario("paper-fig3")
    return sc.replace(gains=dataclasses.replace(sc.gains, k1=0.0, delay_compensation=compensation))


def test_linearised_law_is_eq23s_error_dynamics() -> None:
    """With Eq. 21 off, the finite differences of the law are ë = −(D + αI)(e + γė) +
    A(e + γė)(t − τ) on the paper's graph, written out here by hand."""
    sc = _eq23_only()
    a = sc.adjacency.astype(float)
    d = np.diag(a.sum(axis=1))
    alpha, gamma = sc.gains.alpha, sc.gains.gamma
    loop = formation_loop(sc, "line", 0.8)
    n = 3
    eye = np.eye(3)
    np.testing.assert_allclose(
        loop.b0[3 * n :, : 3 * n], np.kron(-(d + alpha * np.eye(n)), eye), atol=1e-6
    )
    np.testing.assert_allclose(
        loop.b0[3 * n :, 3 * n :], np.kron(-gamma * (d + alpha * np.eye(n)), eye), atol=1e-6
    )
    np.testing.assert_allclose(loop.b1[3 * n :, : 3 * n], np.kron(a, eye), atol=1e-6)
    np.testing.assert_allclose(loop.b1[3 * n :, 3 * n :], np.kron(gamma * a, eye), atol=1e-6)
    np.testing.assert_allclose(loop.lag_m, 0.0, atol=1e-9)
    # the limit binds where the formation-keeping part reaches it: ‖(D + αI) − A‖ = 4 here
    assert loop.limit_binds_m == pytest.approx(sc.gains.accel_limit_mps2 / 4.0, rel=1e-6)


def test_literal_law_lags_by_the_closed_form() -> None:
    """Without prediction the rest point is e = −(L + αI)⁻¹ v₀ τ deg (per axis along v₀),
    L = D − A the Laplacian: docs/paper-notes.md «The literal law's steady lag»."""
    sc = _eq23_only("none")
    tau = 0.5
    a = sc.adjacency.astype(float)
    lap = np.diag(a.sum(axis=1)) - a
    v0 = np.asarray(sc.v0_mps)
    expected = -np.linalg.solve(lap + sc.gains.alpha * np.eye(3), a.sum(axis=1))[:, None] * (
        v0 * tau
    )
    np.testing.assert_allclose(formation_loop(sc, "line", tau).lag_m, expected, atol=1e-6)
    np.testing.assert_allclose(expected[:, 0], [-100.0, -100.0, -120.0], atol=1e-9)  # 80 m a link


def test_the_default_law_decays_as_documented() -> None:
    """docs/delay.md: the largest real part of the default law's roots about paper-fig3's
    line at τ = 0.5, 1, 2 and 3 s."""
    sc = load_scenario("paper-fig3")
    for tau, documented in ((0.5, -0.51), (1.0, -0.30), (2.0, -0.09), (3.0, -0.07)):
        loop = formation_loop(sc, "line", tau)
        rightmost = characteristic_roots(loop.b0, loop.b1, tau, count=1)[0]
        assert round(rightmost.real, 2) == documented, tau
