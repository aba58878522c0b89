"""Scenarios: what a run flies (:mod:`.model`), read from TOML (:mod:`.parser`).

The format is docs/scenarios.md; the bundled scenarios are ``bundled/*.toml``. Callers
import from here: ``from uavlink.scenario import load_scenario, Scenario``.
"""

from __future__ import annotations

from uavlink.scenario.model import (
    MAX_VEHICLE_ID,
    Formation,
    Obstacle,
    Reconfiguration,
    Scenario,
    VehicleSpec,
)
from uavlink.scenario.parser import (
    DEFAULT_SCENARIO,
    ScenarioError,
    bundled_scenarios,
    load_scenario,
    parse_scenario,
    with_law,
)
from uavlink.scenario.shapes import FORMATION_SHAPES

__all__ = [
    "DEFAULT_SCENARIO",
    "FORMATION_SHAPES",
    "MAX_VEHICLE_ID",
    "Formation",
    "Obstacle",
    "Reconfiguration",
    "Scenario",
    "ScenarioError",
    "VehicleSpec",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
    "with_law",
]
