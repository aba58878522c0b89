"""Oracle: the formation control law (Eqs. 11, 13–16, 21, 23) in numpy over vehicles and links.

One call evaluates every vehicle's commanded acceleration for one control tick, given its
own state and the (delayed) neighbour samples it holds, one row per directed link. The
production form is scalar, one vehicle over its links (:func:`uavlink.core.law.vehicle_law`);
tests compare the two. Interpretations of the paper: docs/paper-notes.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uavlink.core.inversion import Saturation
from uavlink.core.law import CLOSING_SPEED_MPS, YIELD_FRACTION, Gains
from uavlink.core.law import MIN_CLEARANCE_M as _MIN_CLEARANCE_M
from uavlink.core.law import MIN_DISTANCE_M as _MIN_DISTANCE_M

__all__ = [
    "ControlOutput",
    "Gains",
    "formation_law",
    "limit_norm",
    "obstacle_field",
    "row_norm",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Per-vehicle commanded acceleration and its parts (all ``(N, 3)``, m/s²).

    ``u = limit_norm(u_G + u_R − u_coll) + u_coll + u_O`` (Eq. 11 with the formation-keeping
    part limited; ``u_coll`` is Eq. 21's term inside ``u_R``);
    ``limited`` has :data:`Saturation.ACCEL_NORM` where that limit bound.
    """

    u: FloatArray
    u_G: FloatArray
    u_O: FloatArray
    u_R: FloatArray
    limited: IntArray


def limit_norm(vec: FloatArray, limit: float | FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Scale rows of ``vec`` to a norm of at most ``limit`` (one, or one per row); also
    return which rows were."""
    norm = row_norm(vec)
    over = norm > limit
    scale = np.where(over, limit / np.where(over, norm, 1.0), 1.0)
    return vec * scale[:, None], over


def obstacle_field(
    p: FloatArray, goal: FloatArray, centres: FloatArray, radii: FloatArray, gains: Gains
) -> FloatArray:
    """Eqs. 14–16: the improved repulsive field of bounding spheres, as an acceleration.

    For each sphere, Eq. 15 gives the unit vector ``e`` from its centre to the vehicle and
    Eq. 16 the tangent point ``c + r e``, so the clearance is ``ρ = |p − c| − r``. Within
    ``ρ ≤ ρ₀`` the field is ``η (1/ρ − 1/ρ₀) ρ_g^n / ρ² · e + (n/2) η (1/ρ − 1/ρ₀)² ρ_g^(n−1)
    · e_g`` (Eq. 14: F_rep1 away from the obstacle, F_rep2 toward the goal), with ``ρ_g``
    the distance to the goal and ``e_g`` its direction. ``p``, ``goal`` ``(N, 3)``;
    ``centres`` ``(M, 3)``; returns ``(N, 3)``.
    """
    n_vehicles = len(p)
    if len(centres) == 0 or not gains.obstacles_enabled:
        return np.zeros((n_vehicles, 3))
    rel = p[:, None, :] - centres[None, :, :]  # (N, M, 3)
    dist = np.maximum(np.linalg.norm(rel, axis=-1), _MIN_DISTANCE_M)
    e = rel / dist[..., None]  # Eq. 15
    rho = np.maximum(dist - radii[None, :], _MIN_CLEARANCE_M)  # |p − p_{i,j}|, Eq. 16
    to_goal = goal - p
    rho_g = np.linalg.norm(to_goal, axis=1)
    e_g = to_goal / np.maximum(rho_g, _MIN_DISTANCE_M)[:, None]
    active = rho <= gains.rho0_m
    inv = np.where(active, 1.0 / rho - 1.0 / gains.rho0_m, 0.0)  # (N, M)
    rg_n = (rho_g**gains.n)[:, None]
    rg_n1 = (np.maximum(rho_g, _MIN_DISTANCE_M) ** (gains.n - 1.0))[:, None]
    rep1 = (gains.eta * inv * rg_n / rho**2)[..., None] * e
    rep2 = (0.5 * gains.n * gains.eta * inv**2 * rg_n1)[..., None] * e_g[:, None, :]
    return np.asarray((rep1 + rep2).sum(axis=1))


@dataclass(frozen=True, slots=True)
class NeighbourSamples:
    """What receivers hold about their neighbours this tick, one row per directed link.

    ``receiver`` ``(E,)`` indexes the receiving vehicle; ``p``, ``v`` ``(E, 3)`` are the
    sender's delayed sample ``p_j(t − τ)``, ``v_j(t − τ)``; ``offsets`` ``(E, 3)`` its
    ``d_j``. ``consensus`` ``(E,)`` weights the link in Eq. 23's consensus sum (``a_ij``,
    0 while no sample exists) and ``collision`` in Eq. 21's sum (``a_ij`` for
    ``collision_scope = "neighbours"``, 1 for ``"all"``; 0 without a sample). ``age_s``
    ``(E,)`` is ``t − t_sample``, the delay actually used. ``desired_m`` ``(E,)`` optionally
    caches ``d_ij = |d_i − d_j|`` (it only changes with the formation).
    """

    receiver: IntArray
    p: FloatArray
    v: FloatArray
    offsets: FloatArray
    consensus: FloatArray
    collision: FloatArray
    age_s: FloatArray
    desired_m: FloatArray | None = None


def formation_law(
    p: FloatArray,
    v: FloatArray,
    offsets: FloatArray,
    p0: FloatArray,
    v0: FloatArray,
    u0: FloatArray,
    neighbours: NeighbourSamples,
    gains: Gains,
    obstacle_centres: FloatArray,
    obstacle_radii: FloatArray,
) -> ControlOutput:
    """Eq. 11 = Eq. 13 + Eqs. 14–16 + Eq. 23 (with Eq. 21) for N vehicles.

    ``p, v, offsets`` ``(N, 3)``: own state and formation offset ``d_i`` (model frame);
    ``p0, v0, u0`` ``(3,)``: the reference ``p_0(t)``, ``v_0`` and its feed-forward
    acceleration; ``obstacle_centres`` ``(M, 3)``, ``obstacle_radii`` ``(M,)``.
    """
    n = len(p)
    recv = neighbours.receiver
    goal = p0[None, :] + offsets
    own_rel = p - offsets  # p_i − d_i
    their_p = neighbours.p
    paper = gains.law == "paper"  # as printed: no prediction, no look-ahead, no limit
    compensation = "none" if paper else gains.delay_compensation
    lookahead_s = 0.0 if paper else gains.goal_lookahead_s
    accel_limit = np.inf if paper else gains.accel_limit_mps2
    consensus_p = their_p  # where Eq. 23's consensus puts the neighbour, and Eq. 21 below
    if compensation != "none":  # Eq. 21: moved on by its own velocity (paper-notes «Prediction»)
        # up to the horizon H, that part fading linearly to nothing at 2H (v_0 beyond)
        age = neighbours.age_s[:, None]
        horizon = gains.prediction_horizon_s
        weight = np.clip(2.0 - age / horizon, 0.0, 1.0) if horizon > 0 else (age <= 0) * 1.0
        their_p = their_p + age * v0[None, :] + weight * age * (neighbours.v - v0[None, :])
        consensus_p = their_p  # "velocity": Eq. 23 as Eq. 21
        if compensation == "reference":  # Eq. 23: by the reference's (paper-notes «Delay»)
            consensus_p = neighbours.p + neighbours.age_s[:, None] * v0[None, :]

    # Eq. 23, delayed consensus: Σ_j a_ij [((p_j(t−τ) − d_j) − (p_i − d_i)) + γ (v_j(t−τ) − v_i)]
    cons = (
        (consensus_p - neighbours.offsets) - own_rel[recv] + gains.gamma * (neighbours.v - v[recv])
    )
    consensus = _sum_per_receiver(neighbours.consensus[:, None] * cons, recv, n)

    # Eq. 21 (corrected, docs/paper-notes.md):
    # −k1 (ρ_ij − d_ij)(ρ_ij − σ)(p_j − p_i)/ρ_ij² for ρ_ij < σ.
    rel = their_p - p[recv]
    look = 0.0 if paper else gains.collision_lookahead_s
    blend = np.zeros(len(recv))
    if look > 0.0:  # a fast-closing pair at its closest approach (paper-notes «Closest approach»)
        w = neighbours.v - v[recv]
        closing, w2, dist = -(rel * w).sum(axis=1), (w * w).sum(axis=1), row_norm(rel)
        ahead = (closing > 0.0) & (w2 > 0.0) & (dist >= _MIN_DISTANCE_M)
        speed = np.where(ahead, closing / np.where(ahead, dist, 1.0), 0.0)  # closing speed
        blend = np.where(ahead, np.clip(speed / CLOSING_SPEED_MPS - 1.0, 0.0, 1.0), 0.0)
        t_c = blend * np.minimum(closing / np.where(ahead, w2, 1.0), look)
        rel = rel + t_c[:, None] * w
    rho = np.maximum(row_norm(rel), _MIN_DISTANCE_M)
    d_ij = (
        neighbours.desired_m
        if neighbours.desired_m is not None
        else row_norm(neighbours.offsets - offsets[recv])
    )
    coeff = np.where(
        rho < gains.sigma_m, -gains.k1 * (rho - d_ij) * (rho - gains.sigma_m) / (rho * rho), 0.0
    )
    collision = _sum_per_receiver((neighbours.collision * coeff)[:, None] * rel, recv, n)

    # Eq. 23, feed-forward and navigation: u_0 − α((p_i − d_i) − p_0 + γ (v_i − v_0))
    navigation = u0[None, :] - gains.alpha * (
        (own_rel - p0[None, :]) + gains.gamma * (v - v0[None, :])
    )
    u_r = collision + consensus + navigation
    target = goal + lookahead_s * v0[None, :]  # Eq. 14's p_g, the slot T_g ahead
    u_g = gains.k_goal * (goal - p) if gains.k_goal else np.zeros_like(p)  # Eq. 13, to the slot
    u_o = obstacle_field(p, target, obstacle_centres, obstacle_radii, gains)
    # Priority (paper-notes "Limits"): formation keeping is scaled to the acceleration limit,
    # the collision (Eq. 21) and obstacle (Eq. 14) terms are added on top, unscaled.
    # While a fast-closing pair is on course to pass well within d_ij, formation keeping
    # yields further (``avoid_limit_mps2``, paper-notes «Limits»).
    conflict = (blend > 0.0) & (neighbours.collision > 0.0) & (rho < YIELD_FRACTION * d_ij)
    repelled = np.bincount(recv, weights=conflict * 1.0, minlength=n)
    avoid_limit = np.inf if paper else gains.avoid_limit_mps2
    limit = np.where(repelled > 0, np.minimum(accel_limit, avoid_limit), accel_limit)
    nav, over = limit_norm(u_g + consensus + navigation, limit)
    limited = np.where(over, int(Saturation.ACCEL_NORM), 0).astype(np.int64)
    return ControlOutput(u=nav + collision + u_o, u_G=u_g, u_O=u_o, u_R=u_r, limited=limited)


def row_norm(vec: FloatArray) -> FloatArray:
    """Euclidean norm of each row of ``vec`` ``(N, 3)``."""
    return np.asarray(np.linalg.norm(vec, axis=1))


def _sum_per_receiver(values: FloatArray, receiver: IntArray, n: int) -> FloatArray:
    out = np.empty((n, 3))
    for axis in range(3):
        out[:, axis] = np.bincount(receiver, weights=values[:, axis], minlength=n)
    return out
