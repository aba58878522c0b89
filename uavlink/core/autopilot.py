"""The vehicle's CRUISE autopilot law: wings level, speed hold and altitude hold.

A SITL vehicle that is not flown OFFBOARD (docs/vehicle.md, "Modes") commands this
acceleration and inverts it like any other (Eqs. 8–10, :mod:`uavlink.core.inversion`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

from uavlink.core.model import Vec3, clip, velocity

__all__ = ["CruiseGains", "cruise_acceleration"]


class CruiseGains(Protocol):
    """The CRUISE gains (the vehicle's settings, MAVLink parameters ``CRZ_*``)."""

    @property
    def cruise_speed_gain_per_s(self) -> float: ...
    @property
    def cruise_alt_gain_per_s2(self) -> float: ...
    @property
    def cruise_climb_gain_per_s(self) -> float: ...
    @property
    def cruise_accel_max_mps2(self) -> float: ...


def cruise_acceleration(
    state: Sequence[float], speed_ref_mps: float, alt_ref_m: float, gains: CruiseGains
) -> Vec3:
    """Commanded acceleration ``u`` (model frame) for wings level, speed hold along the
    velocity and altitude hold (P on speed; PD on altitude).

    ``u = clip(k_V (V_ref − V)) e_V + clip(k_h (h_ref − h) − k_ḣ ḣ) ẑ``, each part limited
    to ``±cruise_accel_max_mps2``; with no lateral component, Eq. 9 gives φ = 0. Eqs. 8–10
    compensate drag and gravity, so P control has no steady-state error.
    """
    a_max = gains.cruise_accel_max_mps2
    vx, vy, vz = velocity(state)
    inv_norm = 1.0 / max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-6)
    along = clip(gains.cruise_speed_gain_per_s * (speed_ref_mps - state[3]), -a_max, a_max)
    vertical = (
        gains.cruise_alt_gain_per_s2 * (alt_ref_m - state[2]) - gains.cruise_climb_gain_per_s * vz
    )
    vertical = clip(vertical, -a_max, a_max)
    k = along * inv_norm
    return k * vx, k * vy, k * vz + vertical
