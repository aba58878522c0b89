"""Thin single-vehicle simulation shell: state, held inputs, the mode's law and the
setpoint mapping of docs/vehicle.md, all maths delegated to the core: the CRUISE law
(:mod:`uavlink.core.autopilot`), the inversion and setpoint mapping
(:mod:`uavlink.core.inversion`) and the model's RK4 (:mod:`uavlink.core.model`), run
interpreted on Python floats (~10–30 µs a call); a vehicle of a swarm flies the RK4
compiled (:meth:`VehicleSim.use_compiled_physics`, ~3 µs a call, the same bits).

Per control tick the vehicle loop calls :meth:`VehicleSim.handle` for the endpoint's events,
:meth:`VehicleSim.advance` over the period, and :meth:`VehicleSim.update_control` to decide
the inputs held over the next period (zero-order hold, docs/reference/conventions.md: the
interval from t_k to t_k+1 flies the setpoint computed from t_k telemetry).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from uavlink.core.airframe import Airframe
from uavlink.core.autopilot import cruise_acceleration
from uavlink.core.battery import battery_reading, electrical_power_w
from uavlink.core.guidance import (
    guided_acceleration,
    line_course,
    orbit_course,
    velocity_acceleration,
)
from uavlink.core.inversion import inputs_from_attitude_setpoint, invert
from uavlink.core.model import Inputs, State, Vec3, limit_inputs, step
from uavlink.mavlink.events import (
    AccelerationSetpoint,
    AttitudeSetpoint,
    Event,
    GuidanceChanged,
    ModeChanged,
    SettingsChanged,
    VelocitySetpoint,
)
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.mavlink.telemetry import Telemetry

__all__ = ["VehicleSim"]


class VehicleSim:
    """One vehicle: ``state`` ``(x, y, z, V, χ, γ)``, the held setpoint, and the inputs
    ``(φ, L, T)`` the mode commanded (``commanded``) and the airframe allowed (``applied``)."""

    def __init__(
        self, state: Sequence[float], settings: VehicleSettings, *, substeps: int = 2
    ) -> None:
        x, y, z, speed, chi, gamma = (float(v) for v in state)
        self.state: State = (x, y, z, speed, chi, gamma)
        self.settings = settings
        self.substeps = substeps
        self.cruise_speed_mps = self.state[3]
        self.cruise_alt_m = self.state[2]
        self._attitude_inputs: Inputs | None = None  # from the last SET_ATTITUDE_TARGET
        self._thrust_fraction = 0.5
        self._accel: Vec3 | None = None  # from the last acceleration setpoint
        self._velocity: VelocitySetpoint | None = None  # from the last velocity setpoint
        # LOITER's orbit (model x, y; m; +1 clockwise) and RTL's destination (model frame)
        self.orbit_center: tuple[float, float] = (x, y)
        self.orbit_radius_m = settings.loiter_radius_m
        self.orbit_direction = 1.0
        self.home_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.leg: tuple[tuple[float, float], tuple[float, float]] | None = None  # AUTO's
        self.energy_used_j = 0.0  # drawn from the battery (uavlink.core.battery)
        self.commanded: Inputs = (0.0, 0.0, 0.0)
        self.applied: Inputs = (0.0, 0.0, 0.0)
        # the compiled RK4 (use_compiled_physics), with the airframe it has the numbers of
        self._compiled: Callable[..., State] | None = None
        self._constants: tuple[Airframe | None, Any] = (None, None)

    def use_compiled_physics(self, kernel: Callable[..., State]) -> None:
        """Fly ``kernel``, :func:`uavlink.control.compiled.vehicle_step`, from the next tick
        on instead of the interpreted :func:`uavlink.core.model.step`: the same arithmetic
        (``tests/unit/test_compiled.py``), several times cheaper, so a vehicle may change
        over at any tick (another thread may call this)."""
        self._compiled = kernel

    @property
    def airframe(self) -> Airframe:
        return self.settings.airframe

    def handle(self, event: Event) -> None:
        if isinstance(event, AttitudeSetpoint):
            if event.thrust is not None:
                self._thrust_fraction = event.thrust
            # docs/vehicle.md: q relative to the current wind axes -> φ, α -> L; thrust × T_max.
            self._attitude_inputs = inputs_from_attitude_setpoint(
                self.state, event.q, self._thrust_fraction, self.airframe
            )
            self._accel = self._velocity = None
        elif isinstance(event, AccelerationSetpoint):
            self._accel = event.u
            self._attitude_inputs = self._velocity = None
        elif isinstance(event, VelocitySetpoint):
            self._velocity = event
            self._attitude_inputs = self._accel = None
        elif isinstance(event, GuidanceChanged):
            self._guide(event)
        elif isinstance(event, ModeChanged):
            self.leg = None
            if event.mode is Mode.CRUISE:
                self.hold_current()
            elif event.mode is Mode.AUTO:  # straight on until the mission's first item guides it
                self.hold_current()
                x, y, chi = self.state[0], self.state[1], self.state[4]
                self.leg = ((x, y), (x + math.cos(chi), y + math.sin(chi)))
            elif event.mode is Mode.LOITER:  # (a guided command's orbit follows it)
                self.hold_current()
                self._orbit_here()
            elif event.mode is Mode.RTL:
                self.hold_current()
                self.orbit_center = (self.home_m[0], self.home_m[1])
                self.orbit_radius_m = self.settings.loiter_radius_m
                self.orbit_direction = 1.0
        elif isinstance(event, SettingsChanged):
            self.settings = event.settings

    def _guide(self, event: GuidanceChanged) -> None:
        """A guided command's references (docs/vehicle.md, "Guided commands")."""
        if event.speed_mps is not None:
            self.cruise_speed_mps = event.speed_mps
        if event.alt_m is not None:
            self.cruise_alt_m = event.alt_m
        if event.leg is not None:
            self.leg = event.leg
        if event.center is not None:
            self.leg = None
            self.orbit_center = event.center
            self.orbit_radius_m = event.radius_m or self.settings.loiter_radius_m
            self.orbit_direction = event.direction or 1.0
        if event.home is not None:
            self.home_m = event.home

    def _orbit_here(self) -> None:
        """LOITER where the vehicle is: the orbit through it, centred to its right."""
        r, chi = self.settings.loiter_radius_m, self.state[4]
        self.orbit_center = (self.state[0] - r * math.sin(chi), self.state[1] + r * math.cos(chi))
        self.orbit_radius_m = r
        self.orbit_direction = 1.0

    def hold_current(self) -> None:
        """CRUISE references := current speed and altitude."""
        self.cruise_speed_mps = self.state[3]
        self.cruise_alt_m = self.state[2]

    def update_control(self, mode: Mode, armed: bool) -> None:
        """Inputs to hold over the next period, from the mode's law."""
        if mode is Mode.OFFBOARD and self._attitude_inputs is not None:
            commanded = self._attitude_inputs
        elif mode is Mode.OFFBOARD and self._accel is not None:
            commanded = invert(self._accel, self.state, self.airframe).inputs
        elif mode is Mode.OFFBOARD and self._velocity is not None:
            sp = self._velocity
            gain = self.settings.offboard_velocity_gain_per_s
            u = velocity_acceleration(self.state, sp.v, sp.a, gain, self.airframe.bank_max_rad)
            commanded = invert(u, self.state, self.airframe).inputs
        elif mode in (Mode.LOITER, Mode.RTL, Mode.AUTO):
            if mode is Mode.AUTO and self.leg is not None:
                course, turn = line_course(self.state, *self.leg)[0], 0.0
            else:
                course, turn = orbit_course(
                    self.state, self.orbit_center, self.orbit_radius_m, self.orbit_direction
                )
            u = guided_acceleration(
                self.state, course, self.cruise_speed_mps, self.cruise_alt_m,
                self.settings, self.airframe.bank_max_rad, turn,
            )  # fmt: skip
            commanded = invert(u, self.state, self.airframe).inputs
        else:
            u = cruise_acceleration(
                self.state, self.cruise_speed_mps, self.cruise_alt_m, self.settings
            )
            commanded = invert(u, self.state, self.airframe).inputs
        if not armed:
            commanded = (commanded[0], commanded[1], 0.0)
        self.commanded = commanded
        self.applied = limit_inputs(self.state, commanded, self.airframe)

    def advance(self, dt_s: float) -> None:
        self.energy_used_j += electrical_power_w(self.applied[2], self.state[3]) * dt_s
        kernel = self._compiled
        if kernel is None:
            self.state = step(self.state, self.applied, dt_s, self.airframe, self.substeps)
        else:
            self.state = self._compiled_step(kernel, self.state, self.applied, dt_s)

    def _compiled_step(
        self, kernel: Callable[..., State], state: State, inputs: Inputs, dt_s: float
    ) -> State:
        airframe = self.airframe
        if self._constants[0] is not airframe:  # (a parameter changed it)
            from uavlink.control.compiled import airframe_constants

            self._constants = (airframe, airframe_constants(airframe))
        x, y, z, speed, chi, gamma = state
        phi, lift, thrust = inputs
        return kernel(
            (float(x), float(y), float(z), float(speed), float(chi), float(gamma)),
            (float(phi), float(lift), float(thrust)),
            float(dt_s), self._constants[1], self.substeps,
        )  # fmt: skip

    def telemetry(self, t_s: float) -> Telemetry:
        s = self.settings
        power = electrical_power_w(self.applied[2], self.state[3])
        battery = battery_reading(
            self.energy_used_j, power, s.battery_capacity_wh, s.battery_voltage_v
        )
        return Telemetry(
            t_s, self.state, self.applied, self.commanded, s, battery, home_m=self.home_m
        )
