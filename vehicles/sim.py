"""Thin single-vehicle simulation shell: state, held inputs, the CRUISE autopilot, the
setpoint mapping of DESIGN §5 — all maths delegated to :mod:`uavlink.dynamics` and
:mod:`uavlink.inversion`.

Per control tick the vehicle loop calls :meth:`VehicleSim.handle` for the endpoint's events,
:meth:`VehicleSim.advance` over the period, and :meth:`VehicleSim.update_control` to decide
the inputs held over the next period (zero-order hold, DESIGN §7: the interval from t_k to
t_k+1 flies the setpoint computed from t_k telemetry).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uavlink.airframe import Airframe
from uavlink.dynamics import limit_inputs, step, velocity
from uavlink.inversion import inputs_from_attitude_setpoint, invert
from uavlink.mavlink import (
    AccelerationSetpoint,
    AttitudeSetpoint,
    Event,
    ModeChanged,
    SettingsChanged,
)
from uavlink.mavlink_params import VehicleSettings
from uavlink.mavlink_states import Mode
from uavlink.mavlink_telemetry import Telemetry

__all__ = ["VehicleSim", "cruise_acceleration"]

FloatArray = NDArray[np.float64]


def cruise_acceleration(
    state: FloatArray, speed_ref_mps: FloatArray, alt_ref_m: FloatArray, settings: VehicleSettings
) -> FloatArray:
    """CRUISE law: commanded acceleration ``u`` ``(N, 3)`` (model frame) for wings level,
    speed hold along the velocity and altitude hold (P on speed; PD on altitude).

    ``u = clip(k_V (V_ref − V)) e_V + clip(k_h (h_ref − h) − k_ḣ ḣ) ẑ``; with no lateral
    component, Eq. 9 gives φ = 0. Eqs. 8–10 (``invert``) compensate drag and gravity, so
    P control has no steady-state error.
    """
    a_max = settings.cruise_accel_max_mps2
    v = velocity(state)
    e_v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-6)
    along = np.clip(settings.cruise_speed_gain_per_s * (speed_ref_mps - state[:, 3]), -a_max, a_max)
    vertical = np.clip(
        settings.cruise_alt_gain_per_s2 * (alt_ref_m - state[:, 2])
        - settings.cruise_climb_gain_per_s * v[:, 2],
        -a_max,
        a_max,
    )
    u = along[:, None] * e_v
    u[:, 2] += vertical
    return u


class VehicleSim:
    """One vehicle (arrays of shape (1, ...)): state, the held setpoint and the applied inputs."""

    def __init__(self, state: FloatArray, settings: VehicleSettings, *, substeps: int = 2) -> None:
        self.state = np.asarray(state, dtype=np.float64).reshape(1, 6).copy()
        self.settings = settings
        self.substeps = substeps
        self.cruise_speed_mps = np.array([self.state[0, 3]])
        self.cruise_alt_m = np.array([self.state[0, 2]])
        self._attitude_inputs: FloatArray | None = None  # (1, 3) from the last SET_ATTITUDE_TARGET
        self._thrust_fraction = 0.5
        self._accel: FloatArray | None = None  # (1, 3) from the last acceleration setpoint
        self.commanded = np.zeros((1, 3))
        self.applied = np.zeros((1, 3))

    @property
    def airframe(self) -> Airframe:
        return self.settings.airframe

    def handle(self, event: Event) -> None:
        if isinstance(event, AttitudeSetpoint):
            if event.thrust is not None:
                self._thrust_fraction = event.thrust
            # DESIGN §5: q relative to the current wind axes -> φ, α -> L; thrust × T_max.
            self._attitude_inputs = inputs_from_attitude_setpoint(
                self.state, event.q[None, :], np.array([self._thrust_fraction]), self.airframe
            )
            self._accel = None
        elif isinstance(event, AccelerationSetpoint):
            self._accel = event.u[None, :]
            self._attitude_inputs = None
        elif isinstance(event, ModeChanged):
            if event.mode is Mode.CRUISE:
                self.hold_current()
        elif isinstance(event, SettingsChanged):
            self.settings = event.settings

    def hold_current(self) -> None:
        """CRUISE references := current speed and altitude."""
        self.cruise_speed_mps = self.state[:, 3].copy()
        self.cruise_alt_m = self.state[:, 2].copy()

    def update_control(self, mode: Mode, armed: bool) -> None:
        """Inputs to hold over the next period, from the mode's law."""
        if mode is Mode.OFFBOARD and self._attitude_inputs is not None:
            commanded = self._attitude_inputs.copy()
        elif mode is Mode.OFFBOARD and self._accel is not None:
            commanded = invert(self._accel, self.state, self.airframe).inputs
        else:
            u = cruise_acceleration(
                self.state, self.cruise_speed_mps, self.cruise_alt_m, self.settings
            )
            commanded = invert(u, self.state, self.airframe).inputs
        if not armed:
            commanded[:, 2] = 0.0
        self.commanded = commanded
        self.applied = limit_inputs(self.state, commanded, self.airframe)

    def advance(self, dt_s: float) -> None:
        self.state = step(self.state, self.applied, dt_s, self.airframe, self.substeps)

    def telemetry(self, t_s: float) -> Telemetry:
        return Telemetry(
            t_s,
            self.state[0].copy(),
            self.applied[0].copy(),
            self.commanded[0].copy(),
            self.settings,
        )
