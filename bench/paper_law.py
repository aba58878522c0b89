"""The paper's law beside uavlink's: the side-by-side table of docs/paper-notes.md.

Flies each case with the batch engine (a log in a temporary folder, read back by the
report, as ``uavlink run --engine batch`` does) and prints one row per case: tracking and
shape error at the end, final pair distances, closest pass, obstacle clearance, saturation,
settle times. Also the collision term's prediction error during the first 10 s of
paper-fig3 for each ``delay_compensation``. Writes JSON (bench/results/paper_law.json).

    python bench/paper_law.py [--out bench/results/paper_law.json]

The table in docs/paper-notes.md («The paper's law, side by side») is this script's output;
``tests/unit/test_paper_law.py`` checks ``uavlink run paper-fig3 --law paper`` against it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.analysis.report import compute_report
from uavlink.core.law import DELAY_COMPENSATIONS, collision_position
from uavlink.core.laws import law_gains
from uavlink.engines.batch import BatchEngine, run_batch
from uavlink.scenario import Scenario, load_scenario

# (label, scenario, gains changes)
CASES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("paper", "paper-fig3", {"law": "paper"}),
    ("uavlink", "paper-fig3", {}),
    ("uavlink, velocity prediction", "paper-fig3", {"delay_compensation": "velocity"}),
    ("uavlink, no prediction", "paper-fig3", {"delay_compensation": "none"}),
    ("uavlink, limit 40 m/s²", "paper-fig3", {"accel_limit_mps2": 40.0}),
    ("uavlink, no closest approach", "paper-fig3", {"collision_lookahead_s": 0.0}),
    ("uavlink, no yielding", "paper-fig3", {"avoid_limit_mps2": math.inf}),
    ("paper", "paper-fig6", {"law": "paper"}),
    ("uavlink", "paper-fig6", {}),
    ("uavlink, velocity prediction", "paper-fig6", {"delay_compensation": "velocity"}),
    ("uavlink, no prediction", "paper-fig6", {"delay_compensation": "none"}),
    ("uavlink, Eq. 14's target the slot", "paper-fig6", {"goal_lookahead_s": 0.0}),
    ("uavlink, limit 40 m/s²", "paper-fig6", {"accel_limit_mps2": 40.0}),
    ("uavlink, obstacle term off", "paper-fig6", {"obstacles_enabled": False}),
    ("paper, obstacle term off", "paper-fig6", {"law": "paper", "obstacles_enabled": False}),
    ("uavlink", "ring12-v-to-line", {}),
    ("uavlink, velocity prediction", "ring12-v-to-line", {"delay_compensation": "velocity"}),
)


def with_gains(scenario: Scenario, **changes: Any) -> Scenario:
    return scenario.replace(gains=dataclasses.replace(scenario.gains, **changes))


def fly(scenario: Scenario) -> dict[str, Any]:
    """The report of ``scenario`` flown by the batch engine (its log written and dropped)."""
    with tempfile.TemporaryDirectory() as folder:
        result = run_batch(scenario, str(Path(folder) / "run.mcap"))
    assert result.run is not None
    return compute_report(result.run)


def row(label: str, name: str, report: dict[str, Any]) -> dict[str, Any]:
    final = report["final"]
    return {
        "scenario": name,
        "law": label,
        "tracking_error_m": final["tracking_error_m"],
        "shape_error_m": final["shape_error_m"],
        "pair_distance_m": final["pair_distance_m"],
        "min_separation_m": report["min_separation_m"],
        "min_obstacle_clearance_m": report["min_obstacle_clearance_m"],
        "saturation_fraction": report["saturation_fraction"],
        "settle_time_s": [r["settle_time_s"] for r in report["reconfigurations"]],
    }


def prediction_error(
    scenario: Scenario, compensation: str, seconds: float = 10.0
) -> tuple[float, float]:
    """The largest distance, over the first ``seconds``, between where Eq. 21 puts a
    neighbour (its delayed sample moved on as ``compensation`` says) and where the
    neighbour is, over links with a sample, and the time of it."""
    sc = with_gains(scenario, delay_compensation=compensation)
    engine = BatchEngine(sc)
    gains = law_gains(sc.gains)
    worst, when = 0.0, 0.0
    for k in range(round(seconds / sc.control_period_s)):
        true_p = engine.state[:, :3].copy()
        t = k * sc.control_period_s
        engine.advance(1)
        samples = engine._samples  # what the law was given this tick
        predicted = np.array(  # where Eq. 21 put each neighbour: the law's own function
            [
                collision_position(samples.pv, samples.age_s, e, gains, sc.v0_mps)
                for e in range(len(samples.age_s))
            ]
        )
        error = np.linalg.norm(predicted - true_p[engine.sender], axis=1)
        error = np.where(samples.collision > 0, error, 0.0)
        if error.max() > worst:
            worst, when = float(error.max()), t
    return worst, when


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench/results/paper_law.json")
    args = parser.parse_args()
    rows = []
    for label, name, changes in CASES:
        rows.append(row(label, name, fly(with_gains(load_scenario(name), **changes))))
        r = rows[-1]
        pairs = " ".join(f"{k}: {v:.1f}" for k, v in r["pair_distance_m"].items())
        clearance = r["min_obstacle_clearance_m"]
        settle = ", ".join("-" if s is None else f"{s:.1f}" for s in r["settle_time_s"])
        print(
            f"| {name} | {label} | {r['tracking_error_m']:.2f} | {r['shape_error_m']:.2f} | {pairs} |"
            f" {r['min_separation_m']:.1f} | {'-' if clearance is None else f'{clearance:.1f}'} |"
            f" {100 * r['saturation_fraction']:.1f} % | {settle} |",
            flush=True,
        )
    predictions = {}
    for compensation in DELAY_COMPENSATIONS:
        worst, when = prediction_error(load_scenario("paper-fig3"), compensation)
        predictions[compensation] = {"max_error_m": worst, "t_s": when}
        print(f"prediction {compensation}: {worst:.1f} m at t = {when:.2f} s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "prediction_first_10_s": predictions}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
