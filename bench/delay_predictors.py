"""Eq. 21's prediction horizon compared: the 10 m check, settling, closest pass, τ = 2 s.

For each prediction horizon H (``prediction_horizon_s``: a neighbour sample of age ``a`` is
moved by ``v_j · a`` up to ``a = H``, that part fading into ``v_0 · a`` by ``2H``; ``inf``:
``v_j · a`` for any age, ``0``: ``v_0 · a`` only) on ``paper-fig3``:

- the 10 m check: the largest distance between where Eq. 21 puts a neighbour and where it
  is, over the first 10 s at the scenario's τ = 0.5 s (``bench/paper_law.py``'s
  ``prediction_error``; the test requires < 10 m);
- at τ = 0.5 s: the triangle's and the line's settling times and the closest pass (the
  report of a whole run);
- at a constant τ = 2 s: the verdict and the largest shape error over the last 20 s
  (``bench/delay_region.py``'s ``fly``).

Prints the markdown table of docs/delay.md ("A predictor that keeps the margin"; each
horizon's margin τ* is in the margin table, ``bench/delay_margin.py --horizons``) and writes
JSON.

    python bench/delay_predictors.py [--horizons inf,1,0.5,0]
        [--out bench/results/delay_predictors.json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices (bench/delay_margin.py)

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from delay_region import fly as fly_tail
from paper_law import fly as fly_report
from paper_law import prediction_error

from uavlink.scenario import load_scenario

HEADER = (
    "| horizon H (s) | 10 m check: largest error, first 10 s (m) | "
    "settle at τ = 0.5 s: triangle, line (s) | closest pass at τ = 0.5 s (m) | "
    "τ = 2 s: verdict, largest shape error (m) |"
)


def candidate(horizon: float) -> dict[str, Any]:
    base = load_scenario("paper-fig3")
    sc = base.replace(gains=dataclasses.replace(base.gains, prediction_horizon_s=horizon))
    error, _ = prediction_error(sc, sc.gains.delay_compensation)
    report = fly_report(sc)
    tail = fly_tail(sc.replace(delay=dataclasses.replace(sc.delay, tau_s=2.0)))
    return {
        "horizon_s": horizon,
        "prediction_error_m": error,
        "settle_s": [r["settle_time_s"] for r in report["reconfigurations"]],
        "closest_pass_m": report["min_separation_m"],
        "tau2_verdict": tail["verdict"],
        "tau2_shape_error_m": tail["max_shape_error_m"],
    }


def markdown(r: dict[str, Any]) -> str:
    def num(x: float | None, fmt: str) -> str:
        return "-" if x is None else ("∞" if math.isinf(x) else format(x, fmt))

    settle = ", ".join(num(s, ".1f") for s in r["settle_s"])
    return (
        f"| {num(r['horizon_s'], 'g')} | "
        f"{r['prediction_error_m']:.1f} | {settle} | {r['closest_pass_m']:.1f} | "
        f"{r['tau2_verdict']}, {num(r['tau2_shape_error_m'], '.2g')} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", default="inf,1,0.5,0")
    parser.add_argument("--out", default="bench/results/delay_predictors.json")
    args = parser.parse_args(argv)
    rows = []
    print(HEADER)
    print("| --- " * 5 + "|")
    for h in args.horizons.split(","):
        rows.append(candidate(float(h)))
        print(markdown(rows[-1]), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "delay_predictors", "results": rows}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
