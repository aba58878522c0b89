"""The delay margin τ* of the formation law: its closed loop linearised about a formation.

About a formation flown at the reference velocity ``v_0``, each vehicle is Eq. 22's double
integrator (``ṗ = v``, ``v̇ = u``; the inversion, Eqs. 8–10, makes the airframe follow
``u``, Eq. 7) and the law (:func:`uavlink.core.law.vehicle_law`, Eqs. 11, 21, 23) is
linearised in the errors ``x = [δp, δv]`` (``3N`` each, in the frame moving with
``p_0``) at a constant link delay τ: its own state enters now, every neighbour sample
τ old (age τ). So

    ẋ(t) = B0(τ) x(t) + B1(τ) x(t − τ),

where ``B0``, ``B1`` hold the law's partial derivatives by central finite differences of
the law itself (no second copy of it): Eq. 23 on the scenario's graph, Eq. 21's stiffness
at the slots, and, where the formation-keeping limit binds at the equilibrium, its
projection. The matrices depend on τ, since a prediction moves a sample by its age. For the
rules without prediction (``delay_compensation = "none"``, ``law = "paper"``) the
equilibrium is not the formation but a steady lag, found first (Newton on the static law).

τ* is the smallest τ at which a root of ``det(sI − B0(τ) − B1(τ) e^{−sτ}) = 0`` crosses the
imaginary axis. The rightmost roots at one τ are the eigenvalues of the delay system's
infinitesimal generator discretised by Chebyshev collocation on ``[−τ, 0]`` (Breda, Maset
and Vermiglio's spectral method), refined by Newton on the characteristic equation; τ is
scanned on a grid and each change of sign of the spectral abscissa bisected. At a crossing
the critical root is ``± iω``, which the imaginary-axis check of the result confirms
(``residual``). docs/delay.md, "The delay margin", gives the figures.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uavlink.core.law import NeighbourSamples, Reference, vehicle_law
from uavlink.core.laws import law_gains
from uavlink.core.topology import law_links
from uavlink.scenario import Scenario

__all__ = [
    "LinearLoop",
    "Margin",
    "characteristic_roots",
    "delay_margin",
    "formation_loop",
    "scenario_margin",
    "spectral_abscissa",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
System = Callable[[float], tuple[FloatArray, FloatArray]]

_FD_STEP = 1e-3  # m and m/s: central differences of the law (its terms are smooth here)
_FD_NOISE = 1e-7  # 1/s², 1/s: what rounding leaves in a difference of exact zeros
_COLLOCATION = 16  # Chebyshev nodes on [−τ, 0]; Newton then refines each root
_NEWTON_STEPS = 30


@dataclass(frozen=True, slots=True)
class LinearLoop:
    """The loop at one τ: ``B0``, ``B1`` ``(6N, 6N)`` (state ``[δp, δv]``, ``3N`` each,
    vehicle-major), the equilibrium lag ``lag_m`` ``(N, 3)`` (``p_i − d_i − p_0``; zero
    where a prediction removes it), the largest formation-keeping acceleration at the
    equilibrium ``keeping_mps2`` and the formation error at which the limit starts to bind,
    ``limit_binds_m`` (inf without a limit): the linear loop holds for errors below it."""

    b0: FloatArray
    b1: FloatArray
    lag_m: FloatArray
    keeping_mps2: float
    limit_binds_m: float


@dataclass(frozen=True, slots=True)
class Margin:
    """τ* (s; inf if stable over the whole scan), the critical root's frequency ω (rad/s)
    and the characteristic equation's residual at ``iω`` (the smallest singular value of
    ``M(iω)`` over the size of its terms: 0 at a root on the imaginary axis); ``unstable`` lists every interval of τ (s) of
    the scan where a root has a positive real part."""

    tau_s: float
    omega_rad_s: float
    residual: float
    unstable: tuple[tuple[float, float], ...]


def _law_inputs(scenario: Scenario, formation: str, tau: float) -> tuple:
    """What :func:`vehicle_law` needs at the formation, the moving frame frozen at the
    line command's reference point: gains (obstacles off: the margin is formation
    flight's), offsets, reference, the links and their sample arrays."""
    gains = law_gains(dataclasses.replace(scenario.gains, obstacles_enabled=False))
    offsets = scenario.formation_offsets(formation)
    p0, v0 = scenario.reference(0.0)
    links = law_links(scenario.adjacency, scenario.gains.collision_scope)
    e = len(links.receiver)
    samples = NeighbourSamples(
        pv=np.zeros((e, 6)), offsets=offsets[links.sender].copy(),
        consensus=links.consensus.copy(), collision=links.collision.copy(),
        age_s=np.full(e, float(tau)),
    )  # fmt: skip
    reference = Reference(tuple(p0), tuple(v0), (0.0, 0.0, 0.0))
    return gains, offsets, reference, links, samples


def _accelerations(
    inputs: tuple, now: FloatArray, delayed: FloatArray, tau: float, *, part: str = "u"
) -> FloatArray:
    """Every vehicle's ``u`` ``(3N,)`` for errors ``now`` and ``delayed`` ``(6N,)`` (the
    neighbour samples' errors, τ old) about the formation moving at ``v_0``. ``part``:
    ``"unlimited"``, the law without the formation-keeping limit; ``"keeping"``, the
    formation-keeping part alone (Eq. 21 off, no limit)."""
    gains, offsets, reference, links, samples = inputs
    if part != "u":
        gains = gains._replace(accel_limit_mps2=math.inf)
    if part == "keeping":
        gains = gains._replace(k1=0.0)
    n = len(offsets)
    p0 = np.asarray(reference.p0)
    v0 = np.asarray(reference.v0)
    dp, dv = now[: 3 * n].reshape(n, 3), now[3 * n :].reshape(n, 3)
    sp, sv = delayed[: 3 * n].reshape(n, 3), delayed[3 * n :].reshape(n, 3)
    j = links.sender
    samples.pv[:, :3] = p0 - v0 * tau + offsets[j] + sp[j]  # p_j(t − τ)
    samples.pv[:, 3:] = v0 + sv[j]
    first = np.searchsorted(links.receiver, np.arange(n + 1))
    u = np.empty((n, 3))
    for i in range(n):
        out = vehicle_law(
            tuple(p0 + offsets[i] + dp[i]), tuple(v0 + dv[i]), tuple(offsets[i]), reference,
            samples, int(first[i]), int(first[i + 1]), gains, np.zeros((0, 3)), np.zeros(0),
        )  # fmt: skip
        u[i] = out.u
    return u.ravel()


def _jacobians(
    inputs: tuple, x_now: FloatArray, x_del: FloatArray, tau: float, part: str = "u"
) -> tuple[FloatArray, FloatArray]:
    """∂u/∂x(t) and ∂u/∂x(t − τ) ``(3N, 6N)`` at ``(x_now, x_del)``, central differences."""
    m = len(x_now)
    j_now, j_del = np.empty((m // 2, m)), np.empty((m // 2, m))
    for k in range(m):
        step = np.zeros(m)
        step[k] = _FD_STEP
        j_now[:, k] = (
            _accelerations(inputs, x_now + step, x_del, tau, part=part)
            - _accelerations(inputs, x_now - step, x_del, tau, part=part)
        ) / (2 * _FD_STEP)
        j_del[:, k] = (
            _accelerations(inputs, x_now, x_del + step, tau, part=part)
            - _accelerations(inputs, x_now, x_del - step, tau, part=part)
        ) / (2 * _FD_STEP)
    # below the differences' precision: zero, so uncoupled axes stay uncoupled (_blocks)
    j_now[np.abs(j_now) < _FD_NOISE] = 0.0
    j_del[np.abs(j_del) < _FD_NOISE] = 0.0
    return j_now, j_del


def _equilibrium(inputs: tuple, tau: float) -> FloatArray:
    """The constant position errors ``(6N,)`` (velocities zero) where every ``u`` is zero:
    the formation itself with a prediction, a steady lag without. Newton's method, first on
    the law without its limit (whose projection is singular where it binds, as at the lag's
    start), then on the law itself, where Eq. 21's term may balance a limited
    formation-keeping part."""
    n = len(inputs[1])
    x = np.zeros(6 * n)
    for part in ("unlimited", "u"):
        for _ in range(_NEWTON_STEPS):
            u = _accelerations(inputs, x, x, tau, part=part)
            if np.abs(u).max() < 1e-9:
                break
            j_now, j_del = _jacobians(inputs, x, x, tau, part=part)
            static = (j_now + j_del)[:, : 3 * n]
            x[: 3 * n] -= np.linalg.lstsq(static, u, rcond=None)[0]
    u = _accelerations(inputs, x, x, tau)
    if np.abs(u).max() > 1e-6:
        raise ArithmeticError(
            f"no equilibrium found at tau = {tau} s (|u| = {np.abs(u).max():.3g})"
        )
    return x


def formation_loop(scenario: Scenario, formation: str, tau: float) -> LinearLoop:
    """The law of ``scenario`` linearised about ``formation`` at a constant delay ``tau``."""
    inputs = _law_inputs(scenario, formation, tau)
    n = len(inputs[1])
    x = _equilibrium(inputs, tau)
    j_now, j_del = _jacobians(inputs, x, x, tau)
    b0 = np.zeros((6 * n, 6 * n))
    b1 = np.zeros((6 * n, 6 * n))
    b0[: 3 * n, 3 * n :] = np.eye(3 * n)
    b0[3 * n :], b1[3 * n :] = j_now, j_del
    keeping = _accelerations(inputs, x, x, tau, part="keeping").reshape(n, 3)
    largest = float(np.linalg.norm(keeping, axis=1).max())
    limit = inputs[0].accel_limit_mps2
    binds = math.inf
    if math.isfinite(limit):
        k_now, k_del = _jacobians(inputs, x, x, tau, part="keeping")
        stiffness = float(np.linalg.norm((k_now + k_del)[:, : 3 * n], 2))
        binds = max(limit - largest, 0.0) / stiffness
    return LinearLoop(b0, b1, x[: 3 * n].reshape(n, 3), largest, binds)


def _chebyshev(m: int) -> tuple[FloatArray, FloatArray]:
    """Chebyshev points ``cos(kπ/m)`` on [−1, 1] (from 1 down) and their differentiation
    matrix (Trefethen, *Spectral Methods in MATLAB*, cheb)."""
    k = np.arange(m + 1)
    x = np.cos(np.pi * k / m)
    c = np.where((k == 0) | (k == m), 2.0, 1.0) * (-1.0) ** k
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1.0 / c) / (dx + np.eye(m + 1))
    d -= np.diag(d.sum(axis=1))
    return x, d


def _blocks(b0: FloatArray, b1: FloatArray) -> list[NDArray[np.int64]]:
    """The state's indices split into the groups that ``B0`` and ``B1`` do not couple (the
    connected components of their pattern): the roots are the union of the groups'."""
    coupled = (np.abs(b0) + np.abs(b1)) > 0
    coupled = coupled | coupled.T
    seen = np.zeros(len(b0), dtype=bool)
    groups = []
    for start in range(len(b0)):
        if seen[start]:
            continue
        stack, group = [start], []
        seen[start] = True
        while stack:
            k = stack.pop()
            group.append(k)
            for j in np.flatnonzero(coupled[k] & ~seen):
                seen[j] = True
                stack.append(int(j))
        groups.append(np.array(sorted(group), dtype=np.int64))
    return groups


def characteristic_roots(
    b0: FloatArray, b1: FloatArray, tau: float, count: int = 6
) -> ComplexArray:
    """The ``count`` rightmost roots of ``det(sI − B0 − B1 e^{−sτ}) = 0``, rightmost first:
    per uncoupled group of the state, the eigenvalues of the collocated generator, each
    refined by Newton's method."""
    groups = _blocks(b0, b1)
    if len(groups) > 1:
        roots = np.concatenate(
            [characteristic_roots(b0[np.ix_(g, g)], b1[np.ix_(g, g)], tau, count) for g in groups]
        )
        return roots[np.argsort(-roots.real)][:count]
    n = len(b0)
    if tau <= 0.0:
        roots = np.linalg.eigvals(b0 + b1)
    else:
        m = _COLLOCATION
        _, d = _chebyshev(m)
        # θ_k = τ (x_k − 1)/2 ∈ [−τ, 0]: node 0 is θ = 0, node m is θ = −τ.
        generator = np.kron(d * (2.0 / tau), np.eye(n))
        generator[:n] = 0.0
        generator[:n, :n] = b0
        generator[:n, m * n :] = b1
        roots = np.linalg.eigvals(generator)
    roots = roots[np.argsort(-roots.real)][: 2 * count + 2]
    refined = np.array([_newton(b0, b1, tau, s) for s in roots])
    unique: list[complex] = []
    for s in refined[np.argsort(-refined.real)]:
        if all(abs(s - t) > 1e-7 * max(1.0, abs(s)) for t in unique):
            unique.append(complex(s))
    return np.array(unique[:count])


def _newton(b0: FloatArray, b1: FloatArray, tau: float, s: complex) -> complex:
    """Newton on ``det M(s)``: ``s ← s − 1 / tr(M⁻¹ M')``, ``M' = I + τ B1 e^{−sτ}``."""
    eye = np.eye(len(b0))
    for _ in range(_NEWTON_STEPS):
        delayed = b1 * np.exp(-s * tau)
        m = s * eye - b0 - delayed
        try:
            trace = np.trace(np.linalg.solve(m, eye + tau * delayed))
        except np.linalg.LinAlgError:
            return s  # exactly a root
        if trace == 0:
            return s
        step = 1.0 / trace
        s -= step
        if abs(step) < 1e-13 * max(1.0, abs(s)):
            break
    return complex(s)


def _residual(b0: FloatArray, b1: FloatArray, tau: float, s: complex) -> float:
    """How singular ``M(s) = sI − B0 − B1 e^{−sτ}`` is: its smallest singular value over
    the scale of its terms, ``|s| + ‖B0‖ + ‖B1‖`` (0 at a root)."""
    m = s * np.eye(len(b0)) - b0 - b1 * np.exp(-s * tau)
    scale = abs(s) + np.linalg.norm(b0, 2) + np.linalg.norm(b1, 2)
    return float(np.linalg.svd(m, compute_uv=False)[-1] / scale)


def spectral_abscissa(system: System, tau: float) -> tuple[float, complex]:
    """The largest real part of the roots at ``tau``, and that root."""
    b0, b1 = system(tau)
    root = characteristic_roots(b0, b1, tau, count=1)[0]
    return float(root.real), complex(root)


def delay_margin(
    system: System, tau_max: float = 5.0, step: float = 0.05, tol: float = 1e-4
) -> Margin:
    """τ* of ``system`` (τ ↦ ``(B0, B1)``) over ``(0, tau_max]``: the scan on a grid of
    ``step``, each change of stability bisected to ``tol``. A system unstable already at
    the first grid point has τ* = 0."""
    taus = np.arange(step, tau_max + step / 2, step)
    signs = [spectral_abscissa(system, float(t))[0] > 0.0 for t in taus]
    edges: list[float] = [0.0] if signs[0] else []
    for k in range(1, len(taus)):
        if signs[k] != signs[k - 1]:
            lo, hi = float(taus[k - 1]), float(taus[k])
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                if (spectral_abscissa(system, mid)[0] > 0.0) == signs[k - 1]:
                    lo = mid
                else:
                    hi = mid
            edges.append(0.5 * (lo + hi))
    if signs[-1]:
        edges.append(math.inf)
    unstable = tuple(zip(edges[::2], edges[1::2], strict=True))
    if not unstable:
        return Margin(math.inf, math.nan, math.nan, ())
    tau_star = unstable[0][0]
    if tau_star == 0.0:
        return Margin(0.0, math.nan, math.nan, unstable)
    b0, b1 = system(tau_star)
    root = characteristic_roots(b0, b1, tau_star, count=1)[0]
    omega = abs(root.imag)
    return Margin(tau_star, omega, _residual(b0, b1, tau_star, 1j * omega), unstable)


def scenario_margin(
    scenario: Scenario, formation: str, tau_max: float = 5.0, step: float = 0.05
) -> Margin:
    """τ* of ``scenario``'s law about ``formation`` (constant delay on every link)."""

    def system(tau: float) -> tuple[FloatArray, FloatArray]:
        loop = formation_loop(scenario, formation, tau)
        return loop.b0, loop.b1

    return delay_margin(system, tau_max, step)
