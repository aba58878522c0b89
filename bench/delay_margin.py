"""The delay margin τ* per law × prediction rule × scenario, from the linearised loop.

For each scenario, law (``uavlink``, ``paper``) and prediction rule (``delay_compensation``
``reference``, ``velocity``, ``none``; the paper's law has none, so one row), and each of
the scenario's formations, :func:`uavlink.analysis.margin.scenario_margin` scans the
constant delay τ over ``(0, --tau-max]``; a scenario's τ* is its formations' smallest.
``--horizons`` adds rows of the default law with other prediction horizons
(``prediction_horizon_s``, "inf": the sample moved by ``v_j · age`` however old). Prints the
markdown table of docs/delay.md ("The delay margin") and writes JSON.

    python bench/delay_margin.py [--scenarios paper-fig3,paper-fig6] [--tau-max 5]
        [--step 0.05] [--horizons inf,1,0.5] [--out bench/results/delay_margin.json]
"""

from __future__ import annotations

import os

# One BLAS thread: the matrices are small, and on a shared machine a pool of BLAS threads
# made each eigenvalue problem eight times slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import math
import time

from benchlib import cpu_steal, stolen_fraction, write_result

from uavlink.analysis.margin import formation_loop, scenario_margin
from uavlink.scenario import Scenario, load_scenario

RULES = (("uavlink", "reference"), ("uavlink", "velocity"), ("uavlink", "none"), ("paper", "-"))
HEADER = (
    "| scenario | law | rule | horizon H (s) | τ* (s) | ω at τ* (rad/s) | formation | "
    "unstable for τ in (s) |"
)


def _fmt(x: float, digits: int = 2) -> str:
    return "∞" if math.isinf(x) else f"{x:.{digits}f}"


def row(scenario: Scenario, law: str, rule: str, horizon: float | None, args: object) -> dict:
    """τ* of one law and rule on one scenario: the smallest over its formations."""
    changes: dict[str, object] = {"law": law}
    if rule != "-":
        changes["delay_compensation"] = rule
    if horizon is not None:
        changes["prediction_horizon_s"] = horizon
    sc = scenario.replace(gains=dataclasses.replace(scenario.gains, **changes))
    per = {}
    for name in sc.formations:
        m = scenario_margin(sc, name, args.tau_max, args.step)  # type: ignore[attr-defined]
        per[name] = m
    name = min(per, key=lambda f: per[f].tau_s)
    worst = per[name]
    loop = formation_loop(sc, name, min(worst.tau_s, args.tau_max))  # type: ignore[attr-defined]
    return {
        "scenario": scenario.name,
        "law": law,
        "rule": rule,
        "horizon_s": sc.gains.prediction_horizon_s,
        "tau_star_s": worst.tau_s,
        "omega_rad_s": worst.omega_rad_s,
        "residual": worst.residual,
        "formation": name if math.isfinite(worst.tau_s) else "-",
        "unstable": {f: [list(i) for i in m.unstable] for f, m in per.items()},
        "limit_binds_m": loop.limit_binds_m,
    }


def markdown(r: dict) -> str:
    intervals = "; ".join(
        f"{f}: " + ", ".join(f"{_fmt(a)}–{_fmt(b)}" for a, b in spans)
        for f, spans in r["unstable"].items()
        if spans
    )
    horizon = "-" if r["rule"] in ("-", "none") else _fmt(r["horizon_s"])
    omega = "-" if math.isnan(r["omega_rad_s"]) else f"{r['omega_rad_s']:.2f}"
    return (
        f"| `{r['scenario']}` | {r['law']} | {r['rule']} | {horizon} | {_fmt(r['tau_star_s'])} | "
        f"{omega} | {r['formation']} | {intervals or '-'} |"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="paper-fig3,paper-fig6")
    parser.add_argument("--tau-max", type=float, default=5.0)
    parser.add_argument("--step", type=float, default=0.05)
    parser.add_argument("--horizons", default="", help="extra horizons of the default law")
    parser.add_argument("--out", default="bench/results/delay_margin.json")
    args = parser.parse_args()
    steal0, started = cpu_steal(), time.perf_counter()
    rows = []
    print(HEADER)
    print("| --- " * 8 + "|")
    for name in args.scenarios.split(","):
        sc = load_scenario(name)
        cases: list[tuple[str, str, float | None]] = [(law, rule, None) for law, rule in RULES]
        cases += [("uavlink", "reference", float(h)) for h in args.horizons.split(",") if h]
        for law, rule, horizon in cases:
            r = row(sc, law, rule, horizon, args)
            rows.append(r)
            print(markdown(r), flush=True)
    steal = stolen_fraction(steal0, cpu_steal())
    wall_s = time.perf_counter() - started
    print(f"{wall_s:.0f} s; host CPU steal {100 * steal:.1f} %", flush=True)
    write_result(args.out, {
        "benchmark": "delay_margin", "tau_max_s": args.tau_max, "step_s": args.step,
        "wall_s": wall_s, "cpu_steal": steal, "results": rows,
    })  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
