"""The paper's scenarios over many seeds: how often the defaults succeed, and how well.

Flies ``paper-fig3``, ``paper-fig6`` and their ``-tvd`` versions once per seed with the
batch engine (no log), one run per process on every core. A seed draws the initial
headings (``Scenario.initial_states``) and, in the ``-tvd`` files, each link's delay
(the sinusoid's phases, the random walk's steps: ``uavlink.core.delay``). Each run is
judged by the report's metrics (:func:`uavlink.analysis.report.compute_report` on the
run's per-tick states) and the paper criteria's figures:

- success: converged (the final formation is the line at 160 ± 0.5 m/s, pair distances
  100/100/200 ± 1 m, shape error below 1 m, the line settled, and on ``paper-fig3`` the
  triangle settled before the line is commanded; ``paper-fig6``'s triangle, our start
  and not the paper's, is counted, not required), closest pass above 20 m and, with
  obstacles, outside every sphere at all times;
- settling time of each reconfiguration (median, p95), closest pass (min, p5), the share of
  control samples with a limit flag, and how many runs bring a pair that is not linked in
  the graph (UAV1–UAV2) within 20 m.

``--settings`` adds variants of the defaults (``default``; ``limit-40``, ``limit-100``: a
formation-keeping limit of 40 or 100 m/s²; ``no-lookahead``: Eq. 21 on the present
distance, not a fast-closing pair's closest approach; ``no-yield``: formation keeping not
limited while such a pair is on course to collide; ``no-history``: no
neighbour sample before the first is due; ``scope-all``: Eq. 21 over every pair;
``horizon-inf``: Eq. 21's ``v_j · age`` for any age). Prints a table (markdown), writes JSON and PNG histograms (closest pass, line
settling) to ``--figures``. Reports the wall time and the host's CPU steal.

    python bench/montecarlo.py [--seeds 200] [--scenarios ...] [--settings default,no-yield]
        [--workers N] [--out bench/results/montecarlo.json] [--figures docs/figures]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from benchlib import cpu_steal, stolen_fraction, write_result

SCENARIOS = ("paper-fig3", "paper-fig6", "paper-fig3-tvd", "paper-fig6-tvd")
SETTINGS: dict[str, dict[str, Any]] = {  # gains to change, and "delay": the profile's
    "default": {},
    "limit-40": {"accel_limit_mps2": 40.0},
    "limit-100": {"accel_limit_mps2": 100.0},
    "no-lookahead": {"collision_lookahead_s": 0.0},
    "no-yield": {"avoid_limit_mps2": math.inf},
    "no-history": {"delay": {"before_start": "none"}},
    "scope-all": {"collision_scope": "all"},
    "horizon-inf": {"prediction_horizon_s": math.inf},
}
SAFETY_DISTANCE_M = 20.0


def fly(job: tuple[str, str, int]) -> dict[str, Any]:
    """One run: scenario ``name`` with ``setting``'s gains and ``seed``; its figures."""
    from uavlink.analysis.report import compute_report
    from uavlink.bus.messages import FormationCommand
    from uavlink.engines.batch import BatchEngine
    from uavlink.log.run_data import RunData
    from uavlink.scenario import load_scenario

    name, setting, seed = job
    base = load_scenario(name)
    gains = {k: v for k, v in SETTINGS[setting].items() if k != "delay"}
    delay = dataclasses.replace(base.delay, **SETTINGS[setting].get("delay", {}))
    sc = base.replace(seed=seed, gains=dataclasses.replace(base.gains, **gains), delay=delay)
    engine = BatchEngine(sc)
    n = len(sc.vehicle_ids)
    p = np.empty((sc.ticks + 1, n, 3))
    v = np.empty((sc.ticks + 1, n, 3))
    for k in range(sc.ticks):
        p[k], v[k] = engine.state[:, :3], engine._velocity()
        engine.advance(1)
    p[-1], v[-1] = engine.state[:, :3], engine._velocity()
    formations = []
    for index, item in enumerate(sc.schedule):  # as the engine commands them
        offsets = sc.formation_offsets(item.formation)
        p0, v0 = sc.reference(item.t_s)
        formations.append(
            FormationCommand(
                id=index + 1,
                name=item.formation,
                t_start=item.t_s,
                offsets={str(i): o.tolist() for i, o in zip(sc.vehicle_ids, offsets, strict=True)},
                offsets_frame={},
                p0=p0.tolist(),
                v0=v0.tolist(),
            )
        )
    run = RunData(
        metadata={"scenario": sc.name, "engine": "batch", "seed": str(seed)},
        ids=list(sc.vehicle_ids),
        t=np.arange(sc.ticks + 1) * sc.control_period_s,
        p=p,
        v=v,
        formations=formations,
        obstacles=[(np.array(o.centre_m), o.radius_m) for o in sc.obstacles],
        control_samples=sc.ticks * n,
        saturated_samples=engine.saturated_samples,
    )
    report = compute_report(run)
    unlinked = [
        (a, b) for a in range(n) for b in range(a + 1, n) if sc.adjacency[a, b] == 0
    ]  # fmt: skip
    pair_d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
    pair_d[:, np.arange(n), np.arange(n)] = np.inf
    when = int(np.argmin(pair_d.min(axis=(1, 2))))
    closest_unlinked = min(
        (float(np.linalg.norm(p[:, a] - p[:, b], axis=1).min()) for a, b in unlinked),
        default=math.inf,
    )
    return {
        "scenario": name,
        "setting": setting,
        "seed": seed,
        "final_ok": _final_ok(report),
        "line_t_s": report["reconfigurations"][-1]["t_s"],
        "settle_s": [r["settle_time_s"] for r in report["reconfigurations"]],
        "closest_pass_m": report["min_separation_m"],
        "closest_pass_t_s": when * sc.control_period_s,
        "closest_unlinked_m": closest_unlinked,
        "clearance_m": report["min_obstacle_clearance_m"],
        "obstacle_clearances_m": [  # each sphere's, in the scenario's order
            float((np.linalg.norm(p - np.array(o.centre_m), axis=2) - o.radius_m).min())
            for o in sc.obstacles
        ],
        "saturation": report["saturation_fraction"],
        "final_shape_error_m": report["final"]["shape_error_m"],
    }


def _final_ok(report: dict[str, Any]) -> bool:
    """The run ends in the line: 160 ± 0.5 m/s, pairs 100/100/200 ± 1 m, shape below 1 m."""
    final = report["final"]
    shape, pairs = final["shape_error_m"], final["pair_distance_m"]
    return bool(
        final["formation"] == "line"
        and all(abs(s - 160.0) <= 0.5 for s in final["speed_mps"].values())
        and abs(pairs["1-2"] - 100.0) <= 1.0
        and abs(pairs["1-3"] - 100.0) <= 1.0
        and abs(pairs["2-3"] - 200.0) <= 1.0
        and shape is not None
        and shape < 1.0
    )


def _converged(r: dict[str, Any]) -> bool:
    """The line reached and settled; on ``paper-fig3`` the triangle settled before the line
    is commanded too (the paper's Fig. 3 shows both). ``paper-fig6``'s triangle is our
    start (the paper's Fig. 6 begins in it): not required (the table counts it)."""
    triangle, line = r["settle_s"][0], r["settle_s"][-1]
    ok = r["final_ok"] and line is not None
    if r["scenario"].startswith("paper-fig3"):
        ok = ok and triangle is not None and triangle < r["line_t_s"]
    return bool(ok)


def _success(r: dict[str, Any]) -> bool:
    clear = r["clearance_m"] is None or r["clearance_m"] > 0.0
    return bool(_converged(r) and r["closest_pass_m"] > SAFETY_DISTANCE_M and clear)


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per scenario and setting: the figures of the table."""
    out = []
    for key in sorted({(r["scenario"], r["setting"]) for r in rows}, key=_order):
        sel = [r for r in rows if (r["scenario"], r["setting"]) == key]
        line = [r["settle_s"][-1] for r in sel if r["settle_s"][-1] is not None]
        first = [r["settle_s"][0] for r in sel if r["settle_s"][0] is not None]
        passes = np.array([r["closest_pass_m"] for r in sel])
        clear = [r["clearance_m"] for r in sel if r["clearance_m"] is not None]
        out.append(
            {
                "scenario": key[0],
                "setting": key[1],
                "runs": len(sel),
                "success": sum(_success(r) for r in sel) / len(sel),
                "converged": sum(_converged(r) for r in sel) / len(sel),
                "failed_seeds": [r["seed"] for r in sel if not _success(r)],
                "triangle_settle_s": _percentiles(first),
                "line_settle_s": _percentiles(line),
                "closest_pass_min_m": float(passes.min()),
                "closest_pass_p5_m": float(np.percentile(passes, 5)),
                "clearance_min_m": min(clear) if clear else None,
                "saturation_mean": float(np.mean([r["saturation"] for r in sel])),
                "unlinked_within_20m": sum(
                    r["closest_unlinked_m"] < SAFETY_DISTANCE_M for r in sel
                ),
            }
        )
    return out


def _order(key: tuple[str, str]) -> tuple[int, int]:
    return SCENARIOS.index(key[0]) if key[0] in SCENARIOS else 99, list(SETTINGS).index(key[1])


def _percentiles(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"median": None, "p95": None, "settled": 0}
    return {"median": float(np.median(xs)), "p95": float(np.percentile(xs, 95)), "settled": len(xs)}


def _s(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table(summary: list[dict[str, Any]]) -> str:
    lines = [
        "| scenario | setting | runs | success | triangle settled: runs, median / p95 (s) | "
        "line settle median / p95 (s) | closest pass min / p5 (m) | clearance min (m) | "
        "saturation | UAV1–UAV2 within 20 m |",
        "| --- " * 10 + "|",
    ]
    for s in summary:
        tri, line = s["triangle_settle_s"], s["line_settle_s"]
        lines.append(
            f"| `{s['scenario']}` | {s['setting']} | {s['runs']} | {100 * s['success']:.1f} % | "
            f"{tri['settled']}, {_s(tri['median'])} / {_s(tri['p95'])} | "
            f"{_s(line['median'])} / {_s(line['p95'])} | "
            f"{s['closest_pass_min_m']:.1f} / {s['closest_pass_p5_m']:.1f} | "
            f"{_s(s['clearance_min_m'])} | {100 * s['saturation_mean']:.1f} % | "
            f"{s['unlinked_within_20m']} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    """Histograms per setting: closest pass and line settling, one colour per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for setting in sorted({r["setting"] for r in rows}, key=list(SETTINGS).index):
        fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
        for name in SCENARIOS:
            sel = [r for r in rows if r["scenario"] == name and r["setting"] == setting]
            if not sel:
                continue
            left.hist([r["closest_pass_m"] for r in sel], bins=30, histtype="step", label=name)
            settle = [r["settle_s"][-1] for r in sel if r["settle_s"][-1] is not None]
            right.hist(settle, bins=30, histtype="step", label=name)
        left.axvline(SAFETY_DISTANCE_M, color="k", ls=":", lw=0.8)
        left.set_xlabel("closest pass (m)")
        right.set_xlabel("line settling time after its command (s)")
        for ax in (left, right):
            ax.set_ylabel("runs")
            ax.grid(alpha=0.3)
        left.legend(fontsize=8)
        runs = len([r for r in rows if r["setting"] == setting])
        fig.suptitle(f"paper scenarios over seeds, setting {setting!r} ({runs} runs)")
        fig.tight_layout()
        path = folder / f"montecarlo-{setting}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=200, help="seeds 1 … N per scenario")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS))
    parser.add_argument("--settings", default="default")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default="bench/results/montecarlo.json")
    parser.add_argument("--figures", default="docs/figures")
    args = parser.parse_args(argv)
    settings = args.settings.split(",")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown or args.seeds < 1:
        print(f"montecarlo: unknown setting {unknown} or --seeds < 1", file=sys.stderr)
        return 2
    jobs = [  # seed by seed, so that a run cut short has every scenario alike
        (name, setting, seed)
        for seed in range(1, args.seeds + 1)
        for setting in settings
        for name in args.scenarios.split(",")
    ]
    # One numba thread and one BLAS thread per worker process: a process per core.
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    steal0, started = cpu_steal(), time.perf_counter()
    rows = []
    context = multiprocessing.get_context("spawn")  # the parent has not imported numba
    with (
        context.Pool(args.workers) as pool,
        Progress(
            "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
            TimeElapsedColumn(),
        ) as progress,
    ):  # fmt: skip
        task = progress.add_task("runs", total=len(jobs))
        for row in pool.imap_unordered(fly, jobs, chunksize=4):
            rows.append(row)
            progress.advance(task)
            if len(rows) % 50 == 0:  # what is flown so far, should the run be cut short
                partial = Path(args.out).with_suffix(".partial.json")
                partial.parent.mkdir(parents=True, exist_ok=True)
                partial.write_text(json.dumps({"runs": rows}))
    wall = time.perf_counter() - started
    steal = stolen_fraction(steal0, cpu_steal())
    rows.sort(key=lambda r: (*_order((r["scenario"], r["setting"])), r["seed"]))
    summary = summarise(rows)
    print(table(summary))
    print(
        f"{len(jobs)} runs in {wall:.0f} s on {args.workers} workers; host CPU steal {100 * steal:.1f} %"
    )
    for path in plot(rows, Path(args.figures)):
        print(f"wrote {path}")
    write_result(
        args.out,
        {
            "benchmark": "montecarlo",
            "seeds": args.seeds,
            "workers": args.workers,
            "wall_s": wall,
            "cpu_steal": steal,
            "summary": summary,
            "runs": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
