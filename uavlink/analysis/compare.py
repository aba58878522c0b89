"""``uavlink verify LOG --scenario FILE``: what another scenario would have commanded.

The log's recorded inputs (states, formation commands, obstacles: :func:`load_inputs`) go
through another scenario's gains, law, delays and airframe (with the log's seed and
vehicle ids), and the commanded ``u`` is compared with the recorded one: per vehicle the
largest and RMS ``|Δu|`` and the first time it exceeded a threshold (docs/verify.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.analysis.verify import (
    LogInputs,
    VerifyError,
    float32_airframe,
    load_inputs,
    rerun_agents,
)
from uavlink.scenario import Scenario

__all__ = ["ComparisonResult", "VehicleDifference", "compare_scenario"]


@dataclass
class VehicleDifference:
    """How one vehicle's recomputed ``u`` differed from the recorded one."""

    sysid: int
    compared: int = 0
    max_du: float = 0.0
    max_du_t: float | None = None
    sum_sq: float = 0.0
    first_above_t: float | None = None
    saturation_changes: int = 0

    @property
    def rms_du(self) -> float:
        return math.sqrt(self.sum_sq / self.compared) if self.compared else 0.0


@dataclass
class ComparisonResult:
    """What :func:`compare_scenario` found (``to_json``: ``uavlink verify --scenario --json``)."""

    path: str
    engine: str
    scenario: str  # the log's
    other: str  # the one recomputed with
    threshold: float
    vehicles: dict[int, VehicleDifference]
    ticks: int = 0
    unverifiable: int = 0
    lost: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "log": self.path, "engine": self.engine, "scenario": self.scenario,
            "recomputed_with": self.other, "threshold_mps2": self.threshold, "ticks": self.ticks,
            "unverifiable": self.unverifiable,
            "vehicles": {
                str(v.sysid): {
                    "compared": v.compared, "max_du_mps2": v.max_du, "max_du_t_s": v.max_du_t,
                    "rms_du_mps2": v.rms_du, "first_above_threshold_t_s": v.first_above_t,
                    "saturation_changes": v.saturation_changes,
                }
                for v in sorted(self.vehicles.values(), key=lambda d: d.sysid)
            },
            "lost": self.lost, "notes": self.notes,
        }  # fmt: skip


def compare_scenario(
    path: str | Path,
    other: Scenario,
    threshold: float = 0.01,
    inputs: LogInputs | None = None,
) -> ComparisonResult:
    """Recompute the log's controls with ``other``'s gains and law; compare ``u``."""
    inputs = inputs or load_inputs(path)
    logged = inputs.scenario
    if sorted(other.vehicle_ids) != sorted(logged.vehicle_ids):
        raise VerifyError(
            f"{other.source}: vehicles {other.vehicle_ids} differ from the log's {logged.vehicle_ids}"
        )
    if other.period_ms != logged.period_ms:
        raise VerifyError(
            f"{other.source}: control period {other.period_ms} ms differs from the log's {logged.period_ms} ms"
        )
    sc = other.replace(seed=logged.seed)
    airframe = float32_airframe(sc.airframe) if inputs.engine == "swarm" else sc.airframe
    result = ComparisonResult(
        str(inputs.path), inputs.engine, logged.name, f"{other.name} ({other.source})", threshold,
        {i: VehicleDifference(i) for i in sc.vehicle_ids}, lost=list(inputs.lost),
    )  # fmt: skip
    result.notes.append(
        "inputs are the recorded states, commands and obstacles; delays drawn with the log's seed"
    )
    ticks = set()
    for rec in rerun_agents(inputs, sc, airframe):
        ticks.add(rec.tick)
        recorded = inputs.controls.get(rec.sysid, {}).get(rec.tick)
        if recorded is None or rec.control is None:
            continue
        if rec.inputs_lost:
            result.unverifiable += 1
            continue
        diff = result.vehicles[rec.sysid]
        du = float(
            np.linalg.norm(np.asarray(rec.control["u"]) - np.asarray(recorded["u"], dtype=float))
        )
        t = float(recorded.get("t", rec.tick * sc.period_ms / 1000.0))
        diff.compared += 1
        diff.sum_sq += du * du
        if du > diff.max_du or diff.max_du_t is None:
            diff.max_du, diff.max_du_t = du, t
        if du > threshold and diff.first_above_t is None:
            diff.first_above_t = t
        if rec.control["saturation"] != recorded.get("saturation"):
            diff.saturation_changes += 1
    result.ticks = len(ticks)
    return result
