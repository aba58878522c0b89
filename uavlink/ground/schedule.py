"""The ground station's formation commands from the scenario (pure), and the options that
every form of ``uavlink ground`` shares.

A scheduled command has id = schedule index + 1, as the batch engine logs them, so the
ids of the two engines agree (docs/ground.md).
"""

from __future__ import annotations

import argparse
import math

from uavlink.bus.messages import FormationCommand, Obstacles, Sphere
from uavlink.bus.session import add_zenoh_arguments
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR
from uavlink.errors import UserError
from uavlink.scenario import Scenario

__all__ = [
    "DEFAULT_LEAD_S",
    "add_ground_arguments",
    "build_command",
    "check_seconds",
    "obstacles_payload",
    "scheduled_commands",
]

DEFAULT_LEAD_S = 2.0  # a command is published this long (sim time) before its t_start


def build_command(scenario: Scenario, ident: int, name: str, t_start: float) -> FormationCommand:
    """The ``FormationCommand`` for formation ``name`` from ``t_start`` (as the batch engine)."""
    offsets = scenario.formation_offsets(name)
    frame = scenario.formations[name].offsets_m
    p0, v0 = scenario.reference(t_start)
    return FormationCommand(
        id=ident,
        name=name,
        t_start=t_start,
        offsets={
            str(i): off.tolist() for i, off in zip(scenario.vehicle_ids, offsets, strict=True)
        },
        offsets_frame={str(i): list(frame[i]) for i in scenario.vehicle_ids},
        p0=p0.tolist(),
        v0=v0.tolist(),
    )


def scheduled_commands(scenario: Scenario) -> list[FormationCommand]:
    """One command per schedule item, id = schedule index + 1."""
    return [
        build_command(scenario, k + 1, item.formation, item.t_s)
        for k, item in enumerate(scenario.schedule)
    ]


def obstacles_payload(scenario: Scenario, t: float = 0.0) -> Obstacles:
    """The scenario's obstacles as the ``obstacles`` payload (bounding spheres)."""
    return Obstacles(
        t=t, spheres=[Sphere(c=list(o.centre_m), r=o.radius_m) for o in scenario.obstacles]
    )


def check_seconds(value: float, option: str, *, positive: bool = False) -> float:
    """``value`` of a seconds option if finite and >= 0 (``positive``: > 0); else UserError."""
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise UserError(
            f"{option}: expected a finite number {'> 0' if positive else '>= 0'}, got {value}"
        )
    return value


def add_ground_arguments(parser: argparse.ArgumentParser, *, one_shot: bool = False) -> None:
    """``--scenario``, ``--lead``, ``--quiet`` and the Zenoh options: the station's, and
    (``one_shot``) those of ``uavlink ground formation``, which requires ``--scenario``."""
    if one_shot:  # `formation NAME`: argparse enforces it (given after `formation NAME`)
        parser.add_argument(
            "--scenario", required=True, metavar=SCENARIO_METAVAR, help=f"{SCENARIO_HELP} (required)"
        )  # fmt: skip
    else:
        parser.add_argument("--scenario", metavar=SCENARIO_METAVAR,
                            help=f"{SCENARIO_HELP} (required, except with --bridge-only)")  # fmt: skip
    parser.add_argument("--lead", type=float, default=DEFAULT_LEAD_S, metavar="S",
                        help=f"publish a command this many seconds of sim time before its start (default {DEFAULT_LEAD_S:g})")  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no live monitor; one line per event")
    add_zenoh_arguments(parser)
