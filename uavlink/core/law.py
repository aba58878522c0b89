"""The formation control law (Eqs. 11, 13–16, 21, 23) for one vehicle over its links.

:func:`vehicle_law` evaluates one vehicle's commanded acceleration for one control tick,
from its own state, its formation offset, the shared reference and the (delayed) samples
of its neighbours. This is the one implementation, and every engine runs it compiled
(``uavlink/control/compiled.py`` registers it with numba, so it keeps to floats, tuples,
named tuples of arrays and ``math``): the formation agents of a process for their
vehicles (``compiled.agents_tick``), the batch engine for all vehicles at once. Python runs it as it
is where a test calls it directly. The batch engine's ``u`` and the
agent's are therefore the same bits, which ``uavlink verify`` relies on.
``tests/oracles/control.py`` is an independent numpy version the tests compare against.
Interpretations of the paper are in docs/paper-notes.md and referenced by section there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from uavlink.core.inversion import Saturation
from uavlink.core.model import Vec3

__all__ = [
    "CLOSING_SPEED_MPS",
    "COMPENSATE_NONE",
    "COMPENSATE_REFERENCE",
    "COMPENSATE_VELOCITY",
    "COMPENSATION_CODES",
    "DELAY_COMPENSATIONS",
    "MIN_CLEARANCE_M",
    "MIN_DISTANCE_M",
    "YIELD_FRACTION",
    "Gains",
    "LawGains",
    "LawOutput",
    "NeighbourSamples",
    "Reference",
    "closest_approach",
    "collision_position",
    "formation_frame",
    "obstacle_field",
    "vehicle_law",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MIN_DISTANCE_M = 1e-3  # guards 1/ρ terms; a real vehicle never gets this close
# Eq. 14's clearance ρ is taken as at least this: inside a sphere (ρ < 0) the printed field is
# undefined, and 1/ρ² at a millimetre (~1e16 m/s²) is beyond any payload's range
# (paper-notes "Inside an obstacle").
MIN_CLEARANCE_M = 1.0
_ACCEL_NORM = int(Saturation.ACCEL_NORM)
# Eq. 21 is taken at the closest approach of pairs closing faster than this, fully from twice it
# (paper-notes «Closest approach»): far above a formation's own drift, far below a crossing's.
CLOSING_SPEED_MPS = 10.0
# Formation keeping yields (``avoid_limit_mps2``) while such a pair's closest approach is
# below this share of its desired distance (paper-notes «Limits»).
YIELD_FRACTION = 0.75


@dataclass(frozen=True, slots=True)
class Gains:
    """Gains of the control law. Names follow the paper.

    ``alpha``, ``gamma``: Eq. 23 (α, γ > 0). ``k1``, ``sigma_m``: Eq. 21 (k₁ > 0; σ the
    interaction distance). ``k_goal``: Eq. 13 (k; 0 switches u^G off, Eq. 23's navigation
    term already pulls toward the slot). ``eta``, ``rho0_m``, ``n``: Eq. 14 (η, ρ₀, n).
    ``accel_limit_mps2``: the formation-keeping part (``u^G`` and Eq. 23 without Eq. 21) is
    scaled to at most this norm before the collision (Eq. 21) and obstacle (Eq. 14) terms
    are added, so avoidance keeps priority (paper-notes "Limits"); none by default.
    ``collision_scope``: which pairs Eq. 21 sums over: ``"neighbours"`` (N_i, the paper)
    or ``"all"`` (every other vehicle, as if sensed on board).
    ``goal_lookahead_s``: the target ``p_g`` of Eq. 14 is the vehicle's slot this far
    ahead on the reference, ``p_0(t + T_g) + d_i`` (paper-notes "Obstacle target"); Eq. 13
    attracts to the slot itself, ``p_0(t) + d_i`` (paper-notes "Goal term").
    ``delay_compensation``: how a neighbour sample of age ``a`` is moved forward before the
    law uses it. ``"reference"`` (the default): Eq. 21 takes it moved by the sample's own
    velocity, ``p_j + v_j a`` (where the neighbour is) up to the age
    ``prediction_horizon_s`` H, fading into ``v_0`` by ``2H`` (:func:`collision_position`),
    Eq. 23's consensus by what the shared reference moved meanwhile, ``p_j + v_0 a``;
    ``"velocity"``: Eq. 23's consensus too as Eq. 21's prediction;
    ``"none"``: both as it is, the literal Eqs. 21 and 23, which leave a steady lag of order
    ``v_0 τ`` behind ``p_0`` and a shape error where degrees differ (paper-notes "Delay",
    "Prediction").
    ``collision_lookahead_s``: Eq. 21 takes a pair closing faster than
    :data:`CLOSING_SPEED_MPS` at its closest approach within this time
    (:func:`closest_approach`; 0: at the present distance; paper-notes "Closest approach").
    ``avoid_limit_mps2``: while Eq. 21 repels such a pair, the formation-keeping part is
    scaled to at most this instead (paper-notes "Limits").
    ``law``: ``"uavlink"`` (the project's law, with the options above) or ``"paper"``:
    Eqs. 11, 13, 14–16, 21 and 23 as printed — no prediction, no look-ahead, no limit, so
    ``delay_compensation``, ``goal_lookahead_s``, ``accel_limit_mps2``,
    ``collision_lookahead_s`` and ``avoid_limit_mps2`` are ignored (paper-notes "The
    paper's law").
    """

    alpha: float = 1.0
    gamma: float = 1.0
    k1: float = 0.5
    sigma_m: float = 250.0
    k_goal: float = 0.0
    eta: float = 2.0e5
    rho0_m: float = 300.0
    n: float = 0.5
    accel_limit_mps2: float = math.inf
    obstacles_enabled: bool = True
    collision_scope: str = "neighbours"
    delay_compensation: str = "reference"
    goal_lookahead_s: float = 10.0
    prediction_horizon_s: float = 0.5
    collision_lookahead_s: float = 2.0
    avoid_limit_mps2: float = 10.0
    law: str = "uavlink"


DELAY_COMPENSATIONS = ("velocity", "reference", "none")
# LawGains.compensation: how a neighbour sample is moved forward by its age
COMPENSATE_NONE, COMPENSATE_REFERENCE, COMPENSATE_VELOCITY = 0, 1, 2
COMPENSATION_CODES = {
    "none": COMPENSATE_NONE,
    "reference": COMPENSATE_REFERENCE,
    "velocity": COMPENSATE_VELOCITY,
}


class LawGains(NamedTuple):
    """:class:`Gains` as numbers, which compiled code takes (the string options become
    numbers: ``obstacles`` = ``obstacles_enabled``, ``compensation`` one of the
    ``COMPENSATE_*`` codes of ``delay_compensation``), as the law the gains name resolves
    them (:func:`uavlink.core.laws.law_gains`)."""

    alpha: float
    gamma: float
    k1: float
    sigma_m: float
    k_goal: float
    eta: float
    rho0_m: float
    n: float
    accel_limit_mps2: float
    goal_lookahead_s: float
    obstacles: bool
    compensation: int
    prediction_horizon_s: float
    collision_lookahead_s: float
    avoid_limit_mps2: float


class Reference(NamedTuple):
    """The formation reference at this tick: ``p_0(t)``, ``v_0`` and its feed-forward
    acceleration ``u_0`` (Eq. 23), model frame."""

    p0: Sequence[float]
    v0: Sequence[float]
    u0: Sequence[float]


class NeighbourSamples(NamedTuple):
    """The incoming links' delayed samples this tick, one row per directed link, the links
    of a receiver consecutive (the caller passes each receiver its ``first:last`` range).

    ``pv`` ``(E, 6)``: the sender's sample ``[p_j(t − τ), v_j(t − τ)]``; ``offsets``
    ``(E, 3)``: its ``d_j``; ``consensus`` ``(E,)`` weights the link in Eq. 23's consensus
    sum (``a_ij``; 0 while no sample exists) and ``collision`` in Eq. 21's sum (``a_ij``
    for ``collision_scope = "neighbours"``, 1 for ``"all"``; 0 without a sample);
    ``age_s`` ``(E,)`` is ``t − t_sample``, the delay actually used.
    """

    pv: FloatArray
    offsets: FloatArray
    consensus: FloatArray
    collision: FloatArray
    age_s: FloatArray


class LawOutput(NamedTuple):
    """One vehicle's commanded acceleration and its parts (m/s², model frame).

    ``u = limit(u_G + u_R − u_coll) + u_coll + u_O`` (Eq. 11 with the formation-keeping part
    limited to ``accel_limit_mps2``, or ``avoid_limit_mps2`` while Eq. 21 repels a
    fast-closing neighbour; ``u_coll`` is Eq. 21's term inside ``u_R``);
    ``limited`` is :data:`Saturation.ACCEL_NORM` where that limit bound, else 0.
    """

    u: Vec3
    u_G: Vec3
    u_O: Vec3
    u_R: Vec3
    limited: int


def formation_frame(v0: FloatArray) -> FloatArray:
    """Rotation ``(3, 3)`` from the formation frame (forward, right, up) to the model frame.

    Forward is the horizontal direction of ``v0`` (north if ``v0`` is vertical or zero).
    """
    heading = math.atan2(v0[1], v0[0]) if math.hypot(v0[0], v0[1]) > 1e-9 else 0.0
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _norm(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


def obstacle_field(
    p: Sequence[float],
    target: Sequence[float],
    centres: FloatArray,
    radii: FloatArray,
    gains: LawGains,
) -> Vec3:
    """Eqs. 14–16: the improved repulsive field of bounding spheres, as an acceleration.

    For each sphere, Eq. 15 gives the unit vector ``e`` from its centre to the vehicle and
    Eq. 16 the tangent point ``c + r e``, so the clearance is ``ρ = |p − c| − r``. Within
    ``ρ ≤ ρ₀`` the field is ``η (1/ρ − 1/ρ₀) ρ_g^n / ρ² · e + (n/2) η (1/ρ − 1/ρ₀)² ρ_g^(n−1)
    · e_g`` (Eq. 14: F_rep1 away from the obstacle, F_rep2 toward the goal), with ``ρ_g``
    the distance to the target ``p_g`` and ``e_g`` its direction. ``centres`` ``(M, 3)``,
    ``radii`` ``(M,)``. ``gains.obstacles`` is the caller's to check (:func:`vehicle_law`).
    """
    px, py, pz = p[0], p[1], p[2]
    to_goal_x, to_goal_y, to_goal_z = target[0] - px, target[1] - py, target[2] - pz
    rho_g = _norm(to_goal_x, to_goal_y, to_goal_z)
    scale_g = max(rho_g, MIN_DISTANCE_M)
    egx, egy, egz = to_goal_x / scale_g, to_goal_y / scale_g, to_goal_z / scale_g  # e_g
    goal_factor = rho_g**gains.n  # ρ_g^n
    goal_factor_1 = (rho_g if rho_g > MIN_DISTANCE_M else MIN_DISTANCE_M) ** (gains.n - 1.0)
    half_n_eta = 0.5 * gains.n * gains.eta
    fx = fy = fz = 0.0
    for m in range(len(radii)):
        dx, dy, dz = px - centres[m, 0], py - centres[m, 1], pz - centres[m, 2]
        dist = max(_norm(dx, dy, dz), MIN_DISTANCE_M)
        rho = max(dist - radii[m], MIN_CLEARANCE_M)  # clearance to the tangent point, Eq. 16
        inv = 1.0 / rho - 1.0 / gains.rho0_m if rho <= gains.rho0_m else 0.0
        away = gains.eta * inv * goal_factor / (rho * rho)  # F_rep1 along e (Eq. 15)
        toward = half_n_eta * (inv * inv) * goal_factor_1  # F_rep2 along e_g
        fx += away * (dx / dist) + toward * egx
        fy += away * (dy / dist) + toward * egy
        fz += away * (dz / dist) + toward * egz
    return fx, fy, fz


def collision_position(
    pv: FloatArray, age_s: FloatArray, e: int, gains: LawGains, v0: Sequence[float]
) -> Vec3:
    """Where Eq. 21 puts the sender of link ``e``: its delayed sample ``pv[e]`` moved on by
    its own velocity over the sample's age, ``p_j + v_j · age``, while the age is within
    the prediction horizon ``H``; beyond it the own-velocity part fades, linearly to
    nothing at ``2H``, into the reference's: ``p_j + v_0 a + w (v_j − v_0) a`` with
    ``w = 2 − a/H`` (paper-notes «Prediction», docs/delay.md «A predictor that keeps the
    margin»). The sample as it is for ``delay_compensation = "none"`` and the paper's law."""
    if gains.compensation == COMPENSATE_NONE:
        return pv[e, 0], pv[e, 1], pv[e, 2]
    age = age_s[e]
    horizon = gains.prediction_horizon_s
    if age <= horizon:
        return pv[e, 0] + age * pv[e, 3], pv[e, 1] + age * pv[e, 4], pv[e, 2] + age * pv[e, 5]
    own = age * max(2.0 - age / horizon, 0.0) if horizon > 0.0 else 0.0  # w · a
    return (
        pv[e, 0] + age * v0[0] + own * (pv[e, 3] - v0[0]),
        pv[e, 1] + age * v0[1] + own * (pv[e, 4] - v0[1]),
        pv[e, 2] + age * v0[2] + own * (pv[e, 5] - v0[2]),
    )


def closest_approach(
    rx: float, ry: float, rz: float, wx: float, wy: float, wz: float, lookahead_s: float
) -> tuple[float, float, float, float]:
    """Where Eq. 21 takes a neighbour at relative position ``r`` closing at relative
    velocity ``w`` (paper-notes «Closest approach»): the pair's relative position at its closest
    approach within ``lookahead_s``, ``r + t_c w`` with ``t_c = min(−r·w/|w|², T_c)``,
    for a pair closing faster than :data:`CLOSING_SPEED_MPS`; blended in linearly up to
    twice that speed, so the term is continuous and a formation at rest (or drifting
    slowly) sees Eq. 21 on the present distance. Returns ``(r', blend)``, ``blend`` in
    [0, 1] (0: ``r`` as it is)."""
    closing = -(rx * wx + ry * wy + rz * wz)  # |r| × the closing speed
    dist = _norm(rx, ry, rz)
    w2 = wx * wx + wy * wy + wz * wz
    if closing <= 0.0 or w2 <= 0.0 or dist < MIN_DISTANCE_M:
        return rx, ry, rz, 0.0
    speed = closing / dist
    blend = min(max(speed / CLOSING_SPEED_MPS - 1.0, 0.0), 1.0)
    t_c = blend * min(closing / w2, lookahead_s)
    return rx + t_c * wx, ry + t_c * wy, rz + t_c * wz, blend


def vehicle_law(
    p: Sequence[float],
    v: Sequence[float],
    offset: Sequence[float],
    reference: Reference,
    links: NeighbourSamples,
    first: int,
    last: int,
    gains: LawGains,
    obstacle_centres: FloatArray,
    obstacle_radii: FloatArray,
) -> LawOutput:
    """Eq. 11 = Eq. 13 + Eqs. 14–16 + Eq. 23 (with Eq. 21) for the vehicle at ``p``, ``v``
    with formation offset ``d_i`` = ``offset``, over its links ``first:last`` of ``links``.
    """
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = v[0], v[1], v[2]
    ox, oy, oz = offset[0], offset[1], offset[2]
    p0, v0, u0 = reference
    rx, ry, rz = px - ox, py - oy, pz - oz  # p_i − d_i
    gamma = gains.gamma
    pv, link_offsets = links.pv, links.offsets
    consensus_x = consensus_y = consensus_z = 0.0
    collision_x = collision_y = collision_z = 0.0
    yielding = False  # a fast-closing neighbour on course to collide: formation keeping yields
    for e in range(first, last):
        qx, qy, qz = collision_position(pv, links.age_s, e, gains, v0)  # where Eq. 21 sees j
        cx, cy, cz = qx, qy, qz  # where Eq. 23's consensus sees it
        if gains.compensation == COMPENSATE_REFERENCE:  # by v_0 (paper-notes "Delay")
            age = links.age_s[e]
            cx, cy, cz = pv[e, 0] + age * v0[0], pv[e, 1] + age * v0[1], pv[e, 2] + age * v0[2]
        jx, jy, jz = link_offsets[e, 0], link_offsets[e, 1], link_offsets[e, 2]  # d_j
        # Eq. 23, delayed consensus: a_ij [((p_j(t−τ) − d_j) − (p_i − d_i)) + γ (v_j(t−τ) − v_i)]
        w = links.consensus[e]
        consensus_x += w * ((cx - jx) - rx + gamma * (pv[e, 3] - vx))
        consensus_y += w * ((cy - jy) - ry + gamma * (pv[e, 4] - vy))
        consensus_z += w * ((cz - jz) - rz + gamma * (pv[e, 5] - vz))
        # Eq. 21 (corrected, docs/paper-notes.md):
        # −k1 (ρ_ij − d_ij)(ρ_ij − σ)(p_j − p_i)/ρ_ij² for ρ_ij < σ, d_ij = |d_j − d_i|.
        ex, ey, ez = qx - px, qy - py, qz - pz
        look = gains.collision_lookahead_s
        conflict = 0.0
        if look > 0.0:  # a fast-closing pair: Eq. 21 at its closest approach (paper-notes)
            ex, ey, ez, conflict = closest_approach(
                ex, ey, ez, pv[e, 3] - vx, pv[e, 4] - vy, pv[e, 5] - vz, look
            )
        rho = max(_norm(ex, ey, ez), MIN_DISTANCE_M)
        desired = _norm(jx - ox, jy - oy, jz - oz)
        coeff = 0.0
        if rho < gains.sigma_m:
            coeff = -gains.k1 * (rho - desired) * (rho - gains.sigma_m) / (rho * rho)
        wc = links.collision[e] * coeff
        if conflict > 0.0 and links.collision[e] > 0.0 and rho < YIELD_FRACTION * desired:
            yielding = True  # a fast-closing pair on course to pass well within d_ij
        collision_x += wc * ex
        collision_y += wc * ey
        collision_z += wc * ez
    # Eq. 23, feed-forward and navigation: u_0 − α((p_i − d_i) − p_0 + γ (v_i − v_0))
    alpha = gains.alpha
    nav_x = u0[0] - alpha * ((rx - p0[0]) + gamma * (vx - v0[0]))
    nav_y = u0[1] - alpha * ((ry - p0[1]) + gamma * (vy - v0[1]))
    nav_z = u0[2] - alpha * ((rz - p0[2]) + gamma * (vz - v0[2]))
    u_goal = (0.0, 0.0, 0.0)
    if gains.k_goal != 0.0:  # Eq. 13: k ρ(p, p_g), p_g the slot p_0 + d_i (paper-notes "Goal term")
        k = gains.k_goal
        u_goal = (k * (p0[0] + ox - px), k * (p0[1] + oy - py), k * (p0[2] + oz - pz))
    # Eq. 14's p_g, the slot T_g ahead: p_0 + d_i + T_g v_0 (paper-notes "Obstacle target")
    look = gains.goal_lookahead_s
    gx = (p0[0] + ox) + look * v0[0]
    gy = (p0[1] + oy) + look * v0[1]
    gz = (p0[2] + oz) + look * v0[2]
    u_obstacle = (0.0, 0.0, 0.0)
    if gains.obstacles and len(obstacle_radii) > 0:  # no call at all without obstacles
        u_obstacle = obstacle_field(p, (gx, gy, gz), obstacle_centres, obstacle_radii, gains)
    # Priority (paper-notes "Limits"): formation keeping is scaled to the acceleration limit,
    # the collision (Eq. 21) and obstacle (Eq. 14) terms are added on top, unscaled.
    fx = u_goal[0] + consensus_x + nav_x
    fy = u_goal[1] + consensus_y + nav_y
    fz = u_goal[2] + consensus_z + nav_z
    norm = _norm(fx, fy, fz)
    limit = gains.accel_limit_mps2
    if yielding and gains.avoid_limit_mps2 < limit:
        limit = gains.avoid_limit_mps2
    scale = limit / norm if norm > limit else 1.0
    u = (
        fx * scale + collision_x + u_obstacle[0],
        fy * scale + collision_y + u_obstacle[1],
        fz * scale + collision_z + u_obstacle[2],
    )
    u_r = (
        collision_x + consensus_x + nav_x,
        collision_y + consensus_y + nav_y,
        collision_z + consensus_z + nav_z,
    )
    return LawOutput(u, u_goal, u_obstacle, u_r, _ACCEL_NORM if norm > limit else 0)
