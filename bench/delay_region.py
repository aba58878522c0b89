"""Where the formation still converges under a time-varying delay: paper-fig3 with every
link's τ(t) a sinusoid of mean τ̄, amplitude A and largest rate R = max |τ̇| = 2πA/P.

It extends ``bench/delay_sweep.py`` (constant τ) to time-varying τ (docs/delay.md,
"Time-varying delay"). Each point flies the whole 200 s of paper-fig3 with the batch
engine (no log) and the paper's gains, for each law asked (``--laws``: "uavlink", the
project's law, and "paper", the literal law, ``law = "paper"``), and judges the
last 20 s as the constant-delay sweep does:

- converged: the largest shape error of those 20 s below 1 m and still shrinking (the
  last 5 s below the first 5 s, or below a micrometre);
- bounded: not converged, but finite and not growing (the last 5 s at most 10 % above the
  first 5 s): the formation holds with an offset or a steady oscillation;
- lost: growing, or not finite.

A = 0 is the constant delay τ̄ (its rate is 0). Prints a table, writes JSON and a PNG
(docs/delay-region.png by default), one panel per mean and law: amplitude across, rate
up, each point coloured by its shape error.

    python bench/delay_region.py [--laws uavlink,paper] [--means 0.25,0.5,...]
        [--amplitudes 0.25,0.5,1.0 (fractions of the mean)] [--rates 0.1,0.25,...]
        [--out bench/results/delay_region.json] [--plot docs/delay-region.png]
    python bench/delay_region.py --replot RESULTS.json ... [--plot ...]   # runs together
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.engines.batch import BatchEngine
from uavlink.scenario import Scenario, load_scenario, with_law

DEFAULT_MEANS = "0.25,0.5,1.0,1.5,2.0"
DEFAULT_AMPLITUDES = "0.25,0.5,1.0"  # fractions of the mean: A = τ̄ reaches τ = 0
DEFAULT_RATES = "0.1,0.25,0.5,1.0,2.0"
TAIL_S = 20.0
EDGE_S = 5.0  # the first and last 5 s of the tail, compared


def sinusoid(sc: Scenario, mean: float, amplitude: float, rate: float) -> Scenario:
    """paper-fig3 with τ(t) = τ̄ + A sin(2π t / P + φ_link), P = 2πA / R (constant if A = 0)."""
    if amplitude == 0.0:
        delay = dataclasses.replace(sc.delay, kind="constant", tau_s=mean, amplitude_s=0.0)
    else:
        period = 2.0 * math.pi * amplitude / rate
        delay = dataclasses.replace(
            sc.delay, kind="sinusoid", tau_s=mean, amplitude_s=amplitude, period_s=period
        )
    return sc.replace(delay=delay)


def fly(sc: Scenario) -> dict[str, Any]:
    """The last 20 s of ``sc`` by the batch engine: shape and tracking errors, the verdict."""
    engine = BatchEngine(sc)
    tail_ticks = int(TAIL_S / sc.control_period_s)
    edge = int(EDGE_S / sc.control_period_s)
    engine.advance(sc.ticks - tail_ticks)
    shape, tracking = [], []
    for _ in range(tail_ticks):
        engine.advance(1)
        p0, _ = sc.reference(engine.tick * sc.control_period_s)
        e = engine.state[:, :3] - engine.offsets
        centre = e.mean(axis=0)
        shape.append(float(np.linalg.norm(e - centre, axis=1).max()))
        tracking.append(float(np.linalg.norm(centre - p0)))
    finite = bool(np.isfinite(shape).all() and np.isfinite(tracking).all())
    first, last = (max(shape[:edge]), max(shape[-edge:])) if finite else (math.nan, math.nan)
    if finite and max(shape) < 1.0 and (last < 1e-6 or last < first):
        verdict = "converged"
    elif finite and last <= 1.1 * first:
        verdict = "bounded"
    else:
        verdict = "lost"
    return {
        "max_shape_error_m": max(shape) if finite else None,
        "max_tracking_error_m": max(tracking) if finite else None,
        "verdict": verdict,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laws", default="uavlink", help="comma-separated: uavlink, paper")
    parser.add_argument("--means", default=DEFAULT_MEANS)
    parser.add_argument("--amplitudes", default=DEFAULT_AMPLITUDES)
    parser.add_argument("--rates", default=DEFAULT_RATES)
    parser.add_argument("--duration", type=float, default=None, help="default: the scenario's")
    parser.add_argument("--out", default="bench/results/delay_region.json")
    parser.add_argument("--plot", default="docs/delay-region.png")
    parser.add_argument(
        "--replot", nargs="+", metavar="JSON", help="fly nothing: plot these results together"
    )
    args = parser.parse_args(argv)
    if args.replot:
        rows = [r for name in args.replot for r in json.loads(Path(name).read_text())["results"]]
        laws = list(dict.fromkeys(r["law"] for r in rows))
        means = sorted({r["mean_s"] for r in rows})
        plot(rows, laws, means, Path(args.plot))
        print(f"wrote {args.plot}")
        return 0
    laws = args.laws.split(",")
    means = [float(x) for x in args.means.split(",")]
    fractions = [float(x) for x in args.amplitudes.split(",")]
    rates = [float(x) for x in args.rates.split(",")]
    base = load_scenario("paper-fig3")
    if args.duration is not None:
        base = base.replace(duration_s=args.duration)
    rows = []
    print(
        f"{'law':>8} {'mean':>5} {'amp':>5} {'rate':>5} {'shape err (m)':>14} {'track err (m)':>14}  verdict"
    )
    for law in laws:
        sc_law = with_law(base, law)
        for mean in means:
            points = [(0.0, 0.0)] + [(f * mean, r) for f in fractions for r in rates]
            for amplitude, rate in points:
                row = {
                    "law": law,
                    "mean_s": mean,
                    "amplitude_s": amplitude,
                    "rate": rate,
                    **fly(sinusoid(sc_law, mean, amplitude, rate)),
                }
                rows.append(row)
                shape = row["max_shape_error_m"]
                track = row["max_tracking_error_m"]
                print(
                    f"{law:>8} {mean:>5.2f} {amplitude:>5.2f} {rate:>5.2f} "
                    f"{shape if shape is not None else math.nan:>14.3g} "
                    f"{track if track is not None else math.nan:>14.3g}  {row['verdict']}",
                    flush=True,
                )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {"benchmark": "delay_region", "scenario": "paper-fig3", "results": rows}, indent=2
        )
        + "\n"
    )
    print(f"wrote {out}")
    plot(rows, laws, means, Path(args.plot))
    print(f"wrote {args.plot}")
    return 0


def plot(rows: list[dict[str, Any]], laws: list[str], means: list[float], path: Path) -> None:
    """One panel per (law, mean): amplitude/mean across, rate up; colour = log10 of the
    shape error, marker = verdict (● converged, ■ bounded, ✕ lost)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(
        len(laws), len(means), figsize=(2.2 * len(means) + 1.4, 2.3 * len(laws) + 1.0),
        sharex=True, sharey=True, squeeze=False, layout="constrained",
    )  # fmt: skip
    norm = LogNorm(1e-6, 1e3)
    markers = {"converged": "o", "bounded": "s", "lost": "X"}
    scatter = None
    for i, law in enumerate(laws):
        for j, mean in enumerate(means):
            ax = axes[i][j]
            sel = [r for r in rows if r["law"] == law and r["mean_s"] == mean]
            for verdict, marker in markers.items():
                pts = [r for r in sel if r["verdict"] == verdict]
                if not pts:
                    continue
                err = [
                    min(max(r["max_shape_error_m"] or 1e3, 1e-6), 1e3) for r in pts
                ]  # not finite: the top of the scale
                scatter = ax.scatter(
                    [r["amplitude_s"] / mean for r in pts],
                    [max(r["rate"], 0.03) for r in pts],  # A = 0 (constant) drawn at the bottom
                    c=err, cmap="viridis", norm=norm, marker=marker, s=55,
                    edgecolors="k", linewidths=0.5, label=verdict,
                )  # fmt: skip
            ax.set_yscale("log")
            ax.axhline(0.5, color="r", ls=":", lw=0.8)
            ax.set_title(f"{law}: τ̄ = {mean:g} s", fontsize=9)
            ax.grid(alpha=0.3, which="both")
            if i == len(laws) - 1:
                ax.set_xlabel("amplitude A / τ̄", fontsize=9)
            if j == 0:
                ax.set_ylabel("max |dτ/dt|", fontsize=9)
    handles = [
        plt.Line2D([], [], marker=m, ls="", color="grey", markeredgecolor="k", label=v)
        for v, m in markers.items()
    ]
    handles.append(plt.Line2D([], [], ls=":", color="r", label="|dτ/dt| = 0.5"))
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    if scatter is not None:
        fig.colorbar(scatter, ax=axes, label="max shape error, last 20 s (m)", shrink=0.9)
    fig.suptitle(
        "paper-fig3, sinusoidal τ(t): where the formation converges "
        "(A = 0, the constant delay, at the bottom)",
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
