"""The control law (Eqs. 11, 13–16, 21, 23): signs, limits, convergence, batching.

Through the numpy oracle (tests/oracles/control.py); the production per-vehicle law is held
to it at the end of this file (and compiled, in tests/unit/test_compiled.py)."""

from __future__ import annotations

import numpy as np
import pytest
from oracles.control import NeighbourSamples, formation_law, limit_norm, obstacle_field

from uavlink.core.inversion import Saturation
from uavlink.core.law import Gains
from uavlink.core.topology import PAPER_ADJACENCY, links

ZERO3 = np.zeros(3)
NO_OBST = (np.zeros((0, 3)), np.zeros(0))


def _samples(
    p: np.ndarray, v: np.ndarray, offsets: np.ndarray, adjacency: np.ndarray, age: float = 0.0
) -> NeighbourSamples:
    recv, send = links(adjacency)
    one = np.ones(len(recv))
    return NeighbourSamples(
        recv, p[send], v[send], offsets[send], one, one, np.full(len(recv), age)
    )


def _law(p, v, offsets, adjacency, gains, p0=ZERO3, v0=ZERO3, obstacles=NO_OBST):
    return formation_law(
        p, v, offsets, p0, v0, ZERO3, _samples(p, v, offsets, adjacency), gains, *obstacles
    )


def test_eq21_repels_below_d_attracts_between_d_and_sigma_and_vanishes_beyond() -> None:
    # no look-ahead (the pair is at rest) and no yielding (the consensus part is subtracted)
    gains = Gains(alpha=0.0, gamma=0.0, k1=1.0, sigma_m=200.0, accel_limit_mps2=1e9,
                  avoid_limit_mps2=np.inf)  # fmt: skip
    adjacency = np.array([[0, 1], [1, 0]])
    offsets = np.array([[0.0, 0, 0], [100.0, 0, 0]])  # d_12 = 100 m
    v = np.zeros((2, 3))

    def force_on_1(gap: float) -> float:
        p = np.array([[0.0, 0, 0], [gap, 0, 0]])
        out = _law(p, v, offsets, adjacency, gains)
        # subtract the consensus part (it pulls toward d as well): isolate Eq. 21 via k1 = 0
        base = _law(
            p,
            v,
            offsets,
            adjacency,
            Gains(alpha=0.0, gamma=0.0, k1=0.0, sigma_m=200.0, accel_limit_mps2=1e9),
        )
        return float(out.u[0, 0] - base.u[0, 0])

    assert force_on_1(50.0) < 0  # too close: pushed away from 2 (−x)
    assert force_on_1(150.0) > 0  # between d and σ: pulled toward 2
    assert force_on_1(100.0) == pytest.approx(0.0)
    assert force_on_1(250.0) == 0.0
    assert abs(force_on_1(5.0)) > abs(force_on_1(50.0))  # grows as the gap closes
    # analytic value at gap 50: −k1 (ρ − d)(ρ − σ)/ρ² · (p_j − p_i) = −(−50)(−150)/2500 · 50
    assert force_on_1(50.0) == pytest.approx(-3.0 * 50.0)


def test_obstacle_field_points_away_is_zero_beyond_rho0_and_grows_inward() -> None:
    gains = Gains(eta=1e6, rho0_m=300.0, n=0.5)
    centre = np.array([[0.0, 0.0, 0.0]])
    radius = np.array([100.0])
    goal = np.array([[5000.0, 0.0, 0.0]])

    def field(x: float, y: float = 0.0) -> np.ndarray:
        return obstacle_field(np.array([[x, y, 0.0]]), goal, centre, radius, gains)[0]

    np.testing.assert_array_equal(field(-401.0), 0.0)  # clearance 301 m > ρ0
    near, nearer = field(-250.0), field(-150.0)
    assert near[0] < 0 and nearer[0] < 0  # pushes back, away from the sphere
    assert np.linalg.norm(nearer) > np.linalg.norm(near)
    # off-axis: the repulsion has a sideways component away from the centre
    side = field(-150.0, 60.0)
    assert side[1] > 0
    # with the obstacle term disabled nothing is produced
    off = obstacle_field(
        np.array([[-150.0, 0, 0]]), goal, centre, radius, Gains(obstacles_enabled=False)
    )
    np.testing.assert_array_equal(off, 0.0)


def test_improved_field_goal_factor() -> None:
    """Eq. 14's ρ_g^n factor: the repulsion is weaker the closer the goal (n > 0)."""
    gains = Gains(eta=1e6, rho0_m=300.0, n=1.0)
    centre, radius = np.array([[0.0, 0.0, 0.0]]), np.array([100.0])
    p = np.array([[-150.0, 0.0, 0.0]])
    far = obstacle_field(p, np.array([[3000.0, 0, 0]]), centre, radius, gains)
    close = obstacle_field(p, np.array([[-100.0, 0, 0]]), centre, radius, gains)
    assert np.linalg.norm(far) > np.linalg.norm(close)


def test_limit_norm_keeps_direction() -> None:
    vec = np.array([[30.0, 40.0, 0.0], [1.0, 0.0, 0.0]])
    out, over = limit_norm(vec, 10.0)
    np.testing.assert_allclose(out[0], [6.0, 8.0, 0.0])
    np.testing.assert_array_equal(out[1], vec[1])
    assert over.tolist() == [True, False]


def test_avoidance_keeps_priority_over_formation_keeping() -> None:
    """The formation part is scaled to accel_limit; Eq. 21 and Eq. 14 come on top unscaled."""
    gains = Gains(accel_limit_mps2=5.0, k1=1.0, sigma_m=200.0)
    offsets = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    p = np.array([[0.0, 0, 0], [20.0, 0, 0]])
    v = np.zeros((2, 3))
    out = _law(p, v, offsets, np.array([[0, 1], [1, 0]]), gains, p0=np.array([5000.0, 0, 0]))
    assert out.limited[0] != 0
    assert out.u[0, 0] < -5.0  # repulsion from vehicle 2 (at +x) wins over the pull to +x


def _linear_closed_loop(adjacency: np.ndarray, alpha: float, gamma: float) -> np.ndarray:
    """State matrix of e = p − d − p0 under Eq. 23 without delay: ë = −(αI + L)(e + γ ė)."""
    n = len(adjacency)
    lap = np.diag(adjacency.sum(axis=1)) - adjacency
    m = alpha * np.eye(n) + lap
    return np.block([[np.zeros((n, n)), np.eye(n)], [-m, -gamma * m]])


def test_consensus_matches_the_linearised_closed_loop() -> None:
    """Eq. 23 on double integrators (Eq. 22) against exp(A t) from A's eigenvectors."""
    gains = Gains(alpha=1.0, gamma=1.0, k1=0.0, accel_limit_mps2=1e12)
    adjacency = PAPER_ADJACENCY
    offsets = np.array([[50.0, 0, 0], [-25.0, -40.0, 0], [-25.0, 40.0, 0]])
    rng = np.random.default_rng(1)
    p = rng.normal(0, 30, (3, 3)) + offsets
    v = rng.normal(0, 5, (3, 3))
    x0 = np.concatenate([p[:, 0] - offsets[:, 0], v[:, 0]])  # x axis of e, p0 = v0 = 0
    a = _linear_closed_loop(adjacency, gains.alpha, gains.gamma)
    eigvals, vecs = np.linalg.eig(a)
    assert eigvals.real.max() == pytest.approx(-0.5)  # slowest mode of the paper's graph
    dt, t_end = 0.01, 8.0
    for _ in range(int(t_end / dt)):  # RK4 of p̈ = u(p, v)

        def acc(pp: np.ndarray, vv: np.ndarray) -> np.ndarray:
            return _law(pp, vv, offsets, adjacency, gains).u

        k1p, k1v = v, acc(p, v)
        k2p, k2v = v + 0.5 * dt * k1v, acc(p + 0.5 * dt * k1p, v + 0.5 * dt * k1v)
        k3p, k3v = v + 0.5 * dt * k2v, acc(p + 0.5 * dt * k2p, v + 0.5 * dt * k2v)
        k4p, k4v = v + dt * k3v, acc(p + dt * k3p, v + dt * k3v)
        p = p + dt / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        v = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    expected = (vecs @ np.diag(np.exp(eigvals * t_end)) @ np.linalg.solve(vecs, x0)).real
    np.testing.assert_allclose(p[:, 0] - offsets[:, 0], expected[:3], atol=1e-6)
    np.testing.assert_allclose(v[:, 0], expected[3:], atol=1e-6)


@pytest.mark.parametrize(
    ("compensation", "converges"), [("velocity", True), ("reference", True), ("none", False)]
)
def test_delayed_consensus_with_a_moving_reference(compensation: str, converges: bool) -> None:
    """τ = 0.5 s, v0 = 160 m/s: compensated samples converge to p0 + d (by v_j or v_0: the
    same once v_j = v_0); raw ones lag."""
    gains = Gains(
        alpha=1.0, gamma=1.0, k1=0.0, accel_limit_mps2=1e12, delay_compensation=compensation
    )
    adjacency = PAPER_ADJACENCY
    recv, send = links(adjacency)
    offsets = np.array([[50.0, 0, 0], [-25.0, -40.0, 0], [-25.0, 40.0, 0]])
    v0 = np.array([160.0, 0.0, 0.0])
    dt, lag = 0.02, 25  # τ = 0.5 s
    p = offsets + np.array([[30.0, -20, 5], [-40, 10, 0], [0, 35, -5]])
    v = np.tile(v0, (3, 1)) + 3.0
    history = [(p.copy(), v.copy())]
    for k in range(3000):  # 60 s, semi-implicit Euler
        old_p, old_v = history[max(0, k - lag)]
        age = np.full(len(recv), min(k, lag) * dt)
        samples = NeighbourSamples(
            recv,
            old_p[send],
            old_v[send],
            offsets[send],
            np.ones(len(recv)),
            np.ones(len(recv)),
            age,
        )
        u = formation_law(p, v, offsets, v0 * k * dt, v0, ZERO3, samples, gains, *NO_OBST).u
        v = v + dt * u
        p = p + dt * v
        history.append((p.copy(), v.copy()))
    error = np.linalg.norm(p - offsets - v0 * 3000 * dt, axis=1).max()
    if converges:
        assert error < 1e-3
    else:
        assert error > 10.0  # the literal Eq. 23 lags behind p0 by ~v0 τ (paper-notes "Delay")


def test_batched_law_equals_each_agent_alone() -> None:
    """The batch engine's N-vehicle call equals N one-vehicle calls with each one's links."""
    rng = np.random.default_rng(7)
    n = 8
    adjacency = np.zeros((n, n), dtype=np.int64)
    idx = np.arange(n)
    adjacency[idx, (idx + 1) % n] = adjacency[(idx + 1) % n, idx] = 1
    adjacency[0, 4] = adjacency[4, 0] = 1
    p = rng.normal(0, 200, (n, 3))
    v = rng.normal(0, 20, (n, 3)) + np.array([150.0, 0.0, 0.0])
    offsets = rng.normal(0, 50, (n, 3))
    obstacles = (np.array([[100.0, 50.0, 0.0]]), np.array([60.0]))
    gains = Gains(k_goal=0.1)
    p0, v0 = np.array([10.0, 5.0, 0.0]), np.array([150.0, 0.0, 0.0])
    recv, send = links(adjacency)
    age = rng.uniform(0.1, 0.6, len(recv))
    delayed_p = p[send] + rng.normal(0, 5, (len(recv), 3))
    delayed_v = v[send]
    both = NeighbourSamples(
        recv, delayed_p, delayed_v, offsets[send], np.ones(len(recv)), np.ones(len(recv)), age
    )
    batched = formation_law(p, v, offsets, p0, v0, ZERO3, both, gains, *obstacles)
    for i in range(n):
        sel = recv == i
        mine = NeighbourSamples(
            np.zeros(sel.sum(), dtype=np.int64), delayed_p[sel], delayed_v[sel], offsets[send][sel],
            np.ones(sel.sum()), np.ones(sel.sum()), age[sel],
        )  # fmt: skip
        alone = formation_law(
            p[i : i + 1], v[i : i + 1], offsets[i : i + 1], p0, v0, ZERO3, mine, gains, *obstacles
        )
        np.testing.assert_allclose(alone.u[0], batched.u[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(alone.u_R[0], batched.u_R[i], rtol=1e-12, atol=1e-12)


def _fly_double_integrator(gains: Gains, seconds: float = 120.0) -> np.ndarray:
    """Three point masses (p̈ = u, Eq. 7) on the paper's graph with fresh samples (τ = 0),
    a reference at 160 m/s: where each vehicle ends relative to its slot ``(3, 3)``."""
    recv, send = links(PAPER_ADJACENCY)
    offsets = np.array([[57.7, 0, 0], [-28.9, -50.0, 0], [-28.9, 50.0, 0]])
    v0 = np.array([160.0, 0.0, 0.0])
    p = offsets + np.array([[300.0, -200, 50], [-400, 100, 0], [0, 350, -50]])
    v = np.tile(v0, (3, 1)) * 0.7
    dt = 0.02
    steps = round(seconds / dt)
    for k in range(steps):
        one = np.ones(len(recv))
        samples = NeighbourSamples(recv, p[send], v[send], offsets[send], one, one, 0.0 * one)
        u = formation_law(p, v, offsets, v0 * k * dt, v0, ZERO3, samples, gains, *NO_OBST).u
        v = v + dt * u
        p = p + dt * v
    return np.asarray(p - offsets - v0 * steps * dt)


@pytest.mark.parametrize("k_goal", [0.1, 0.5])
def test_goal_term_settles_on_the_slots(k_goal: float) -> None:
    """Eq. 13 attracts to the slot itself (paper-notes «Goal term»): with k > 0 the formation
    settles on its slots. With the 10 s look-ahead target it settled k T_g v_0 / (α + k)
    ahead (+145 m at k = 0.1); here every vehicle ends within a millimetre (the loop is
    exponentially stable, its slowest mode e^(−0.3 t) or faster: after 120 s, 1e-15 of the
    initial 500 m)."""
    gains = Gains(alpha=1.0, gamma=1.0, k1=0.0, k_goal=k_goal, accel_limit_mps2=1e12)
    assert np.linalg.norm(_fly_double_integrator(gains), axis=1).max() < 1e-3


def test_paper_law_is_the_printed_equations() -> None:
    """``law = "paper"``: no prediction (the sample as it is), no look-ahead (Eq. 14's p_g
    is the slot, Eq. 21 on the present distance), no limit, whatever the other options say."""
    rng = np.random.default_rng(5)
    p = rng.normal(0.0, 80.0, (3, 3))
    v = rng.normal(0.0, 5.0, (3, 3)) + np.array([160.0, 0, 0])
    offsets = np.array([[57.7, 0, 0], [-28.9, -50.0, 0], [-28.9, 50.0, 0]])
    samples = _samples(p, v, offsets, PAPER_ADJACENCY, age=0.5)
    obstacles = (np.array([[100.0, 0.0, 0.0]]), np.array([30.0]))
    v0, p0 = np.array([160.0, 0, 0]), np.zeros(3)
    options = {"k_goal": 0.2, "eta": 1e6, "accel_limit_mps2": 1.0, "goal_lookahead_s": 10.0}
    paper = formation_law(
        p, v, offsets, p0, v0, ZERO3, samples,
        Gains(law="paper", delay_compensation="velocity", **options), *obstacles,
    )  # fmt: skip
    literal = formation_law(
        p, v, offsets, p0, v0, ZERO3, samples,
        Gains(**{**options, "accel_limit_mps2": np.inf, "goal_lookahead_s": 0.0},
              delay_compensation="none", collision_lookahead_s=0.0, avoid_limit_mps2=np.inf),
        *obstacles,
    )  # fmt: skip
    np.testing.assert_array_equal(paper.u, literal.u)
    assert not paper.limited.any()
    assert np.linalg.norm(paper.u, axis=1).max() > 1.0  # the limit would have bound


def _head_on(closing_mps: float, miss_m: float = 2.0, gap_m: float = 300.0):
    """Two linked vehicles ``gap_m`` apart along x, ``miss_m`` apart across it, flying at
    each other at ``closing_mps`` (d_12 = 100 m)."""
    p = np.array([[0.0, 0.0, 3000.0], [gap_m, miss_m, 3000.0]])
    v = np.array([[closing_mps / 2, 0.0, 0.0], [-closing_mps / 2, 0.0, 0.0]])
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0]])
    return p, v, offsets, np.array([[0, 1], [1, 0]])


def test_a_fast_closing_pair_is_turned_apart_across_its_course_before_eq21_reaches_it() -> None:
    """paper-notes «Closest approach»: 300 m apart (beyond σ = 250 m, where Eq. 21 on the
    present distance is zero) and closing at 200 m/s with a 2 m miss, each vehicle is
    pushed away from the other across the closing velocity, the two pushes opposite."""
    p, v, offsets, adjacency = _head_on(200.0)
    keep = {"alpha": 0.0, "gamma": 0.0, "avoid_limit_mps2": np.inf}  # no yielding here
    base = _law(p, v, offsets, adjacency, Gains(**keep, k1=0.0)).u  # all but Eq. 21
    eq21 = _law(p, v, offsets, adjacency, Gains(**keep)).u - base
    assert eq21[0, 1] < -100.0 and eq21[1, 1] > 100.0  # vehicle 2 passes on 1's +y side
    assert abs(eq21[0, 0]) < 0.05 * abs(eq21[0, 1])  # across the course, not along it
    np.testing.assert_allclose(eq21[1], -eq21[0], rtol=1e-9)
    present = _law(p, v, offsets, adjacency, Gains(**keep, collision_lookahead_s=0.0)).u
    np.testing.assert_array_equal(present - base, np.zeros((2, 3)))


@pytest.mark.parametrize("closing_mps", [0.0, 5.0, 10.0])
def test_a_slow_pair_sees_eq21_on_its_present_distance(closing_mps: float) -> None:
    """At or below CLOSING_SPEED_MPS of closing speed (a formation drifting) the law is
    Eq. 21 on the present distance, bit for bit: the linearisation of docs/delay.md."""
    p, v, offsets, adjacency = _head_on(closing_mps, miss_m=30.0, gap_m=90.0)
    gains = Gains(alpha=0.0, gamma=0.0)
    present = Gains(alpha=0.0, gamma=0.0, collision_lookahead_s=0.0, avoid_limit_mps2=np.inf)
    out, ref = _law(p, v, offsets, adjacency, gains), _law(p, v, offsets, adjacency, present)
    np.testing.assert_array_equal(out.u, ref.u)
    assert np.abs(out.u).max() > 0.0  # Eq. 21 does act (90 m < d)


def test_formation_keeping_yields_while_a_fast_closing_pair_is_on_course_to_collide() -> None:
    """paper-notes «Limits»: formation keeping, far from the slots, is scaled to
    ``avoid_limit_mps2`` while the pair's predicted miss is below YIELD_FRACTION d_ij, and
    not once the pair is clear of it (the same pair, 150 m across)."""
    p, v, offsets, adjacency = _head_on(200.0)
    p0 = np.array([-5000.0, 0.0, 3000.0])  # the slots 5 km behind: hundreds of m/s²
    gains = Gains(avoid_limit_mps2=10.0)
    out = _law(p, v, offsets, adjacency, gains, p0=p0)
    assert (out.limited == int(Saturation.ACCEL_NORM)).all()
    clear_p, *_ = _head_on(200.0, miss_m=150.0)
    clear = _law(clear_p, v, offsets, adjacency, gains, p0=p0)
    assert not clear.limited.any()
    unlimited = _law(p, v, offsets, adjacency, Gains(avoid_limit_mps2=np.inf), p0=p0)
    assert not unlimited.limited.any()
