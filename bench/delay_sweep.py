"""Sweep a constant link delay τ on paper-fig3 (α = γ = 1) for several prediction rules.

For each τ and each case (the default law; the default law with Eq. 21's ``v_j · age``
prediction for any age, ``prediction_horizon_s = inf``; no prediction,
``delay_compensation = "none"``; and, asked for, ``limit-40``: the default with the 40 m/s²
formation-keeping limit the paper scenarios had) it flies the whole scenario with the batch engine (no log)
and judges the last 20 s as ``bench/delay_region.py`` does (its ``fly``): the largest shape
and tracking errors and the verdict (converged: shape error below 1 m and still shrinking;
bounded: not growing; lost). Prints the markdown table of docs/delay.md ("Constant-delay
sweep"), writes JSON and a PNG (docs/delay-sweep.png by default).

    python bench/delay_sweep.py [--taus 0.5,1.0,...] [--cases reference,horizon-inf,none]
        [--out bench/results/delay_sweep.json] [--plot docs/delay-sweep.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from benchlib import cpu_steal, stolen_fraction, write_result
from delay_region import fly

from uavlink.scenario import load_scenario

DEFAULT_TAUS = "0.5,1.0,1.25,1.5,2.0,3.0"
CASES: dict[str, dict[str, Any]] = {
    "reference": {},  # the default law, as bundled
    "horizon-inf": {"prediction_horizon_s": math.inf},
    "none": {"delay_compensation": "none"},
    "limit-40": {"accel_limit_mps2": 40.0},  # the formation-keeping limit the scenarios had
}
HEADER = (
    "| case | τ (s) | largest shape error, last 20 s (m) | largest tracking error (m) | verdict |"
)


def sweep_row(case: str, tau: float) -> dict[str, Any]:
    sc = load_scenario("paper-fig3")
    sc = sc.replace(
        delay=dataclasses.replace(sc.delay, tau_s=tau),
        gains=dataclasses.replace(sc.gains, **CASES[case]),
    )
    return {"case": case, "tau_s": tau, **fly(sc)}


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.2g}"


def markdown(row: dict[str, Any]) -> str:
    return (
        f"| {row['case']} | {row['tau_s']:g} | {_g(row['max_shape_error_m'])} | "
        f"{_g(row['max_tracking_error_m'])} | {row['verdict']} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--taus", default=DEFAULT_TAUS)
    parser.add_argument("--cases", default="reference,horizon-inf,none")
    parser.add_argument("--out", default="bench/results/delay_sweep.json")
    parser.add_argument("--plot", default="docs/delay-sweep.png")
    args = parser.parse_args(argv)
    taus = [float(x) for x in args.taus.split(",")]
    cases = args.cases.split(",")
    if any(c not in CASES for c in cases):
        print(f"delay_sweep: --cases must be among {', '.join(CASES)}", file=sys.stderr)
        return 2
    rows = []
    steal0 = cpu_steal()
    print(HEADER)
    print("| --- " * 5 + "|")
    for case in cases:
        for tau in taus:
            row = sweep_row(case, tau)
            rows.append(row)
            print(markdown(row), flush=True)
    steal = stolen_fraction(steal0, cpu_steal())
    print(f"host CPU steal {100 * steal:.1f} %", flush=True)
    write_result(args.out, {
        "benchmark": "delay_sweep", "scenario": "paper-fig3", "cpu_steal": steal,
        "results": rows,
    })  # fmt: skip
    if args.plot:
        plot(rows, cases, Path(args.plot))
        print(f"wrote {args.plot}")
    return 0


def plot(rows: list[dict[str, Any]], cases: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    labels = {
        "reference": "default (v_j·age within 0.5 s, fading by 1 s)",
        "horizon-inf": "v_j·age for any age",
        "none": "no prediction",
        "limit-40": "default with a 40 m/s² formation-keeping limit",
    }
    for case, marker in zip(cases, "osd^", strict=False):
        sel = [r for r in rows if r["case"] == case]
        ys = [np.nan if r["max_shape_error_m"] is None else r["max_shape_error_m"] for r in sel]
        ax.semilogy(
            [r["tau_s"] for r in sel], np.maximum(ys, 1e-12), marker=marker, label=labels[case]
        )
    ax.axhline(1.0, color="k", ls=":", lw=0.8)
    ax.set_xlabel("constant link delay τ (s)")
    ax.set_ylabel("largest shape error, last 20 s (m)")
    ax.set_title("paper-fig3, α = γ = 1: shape error at the end against τ")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
