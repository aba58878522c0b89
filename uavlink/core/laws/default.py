"""``law = "uavlink"``, the default: Eqs. 11, 13–16, 21 and 23 with the project's four
additions (docs/paper-notes.md): neighbour samples moved forward by their age
(``delay_compensation``, "Prediction"), Eq. 14's target on the slot ahead
(``goal_lookahead_s``, "Obstacle target"), Eq. 21 at a fast-closing pair's closest approach
(``collision_lookahead_s``, "Closest approach") and formation keeping limited below avoidance
(``accel_limit_mps2``, ``avoid_limit_mps2``, "Limits")."""

from __future__ import annotations

from uavlink.core.law import COMPENSATION_CODES, Gains, LawGains

__all__ = ["NAME", "resolve"]

NAME = "uavlink"


def resolve(gains: Gains) -> LawGains:
    """Every gain and option as the scenario sets it."""
    return LawGains(
        float(gains.alpha), float(gains.gamma), float(gains.k1), float(gains.sigma_m),
        float(gains.k_goal), float(gains.eta), float(gains.rho0_m), float(gains.n),
        float(gains.accel_limit_mps2), float(gains.goal_lookahead_s),
        bool(gains.obstacles_enabled), COMPENSATION_CODES[gains.delay_compensation],
        float(gains.prediction_horizon_s), float(gains.collision_lookahead_s),
        float(gains.avoid_limit_mps2),
    )  # fmt: skip
