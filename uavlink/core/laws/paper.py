"""``law = "paper"``: Eqs. 11, 13, 14–16, 21 and 23 as printed (docs/paper-notes.md, "The
paper's law"): no prediction of delayed samples, Eq. 14's target on the slot itself, Eq. 21
on the present distance, no limit on formation keeping. ``delay_compensation``,
``goal_lookahead_s``, ``accel_limit_mps2``, ``collision_lookahead_s`` and
``avoid_limit_mps2`` are ignored; the shared equations then compute the printed law with
no branch of their own."""

from __future__ import annotations

import math

from uavlink.core.law import COMPENSATE_NONE, Gains, LawGains
from uavlink.core.laws.default import resolve as resolve_default

__all__ = ["NAME", "resolve"]

NAME = "paper"


def resolve(gains: Gains) -> LawGains:
    """The scenario's gains with no compensation, no look-aheads and no limits."""
    return resolve_default(gains)._replace(
        accel_limit_mps2=math.inf,
        goal_lookahead_s=0.0,
        compensation=COMPENSATE_NONE,
        collision_lookahead_s=0.0,
        avoid_limit_mps2=math.inf,
    )
