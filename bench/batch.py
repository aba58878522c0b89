"""Batch-engine throughput: vehicle-steps per second for N = 3 … 10,000 on a ring.

A vehicle-step is one control tick of one vehicle: delay selection, the whole control
law (Eqs. 11–23), the inversion (Eqs. 8–10) and RK4 with the scenario's physics
sub-steps. The baseline flies the same maths vehicle by vehicle (N = 1 calls in a Python
loop), which is what a per-vehicle implementation pays. Prints a table, writes JSON.

    python bench/batch.py [--out bench/results/batch.json] [--sizes 3,100,1000,10000]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np
from benchlib import cpu_steal, stolen_fraction, write_result

from uavlink.core.control import NeighbourSamples, formation_law
from uavlink.core.dynamics import step, velocity
from uavlink.core.inversion import invert
from uavlink.engines.batch import BatchEngine
from uavlink.scenario import Scenario, parse_scenario


def ring_scenario(n: int, substeps: int = 2) -> Scenario:
    rows = max(1, int(np.sqrt(n)))
    lines = [
        'name = "bench-ring"', "duration_s = 100000.0", "control_period_s = 0.02",
        f"physics_substeps = {substeps}", "seed = 1", '[topology]', 'graph = "ring"',
        "[delay]", "tau_s = 0.5", "[reference]", "p0 = [0.0, 0.0, 3000.0]", "v0 = [150.0, 0.0, 0.0]",
        "[formations.line]", 'shape = "line"', "spacing_m = 60.0",
    ]  # fmt: skip
    for i in range(n):
        x, y = -(i // rows) * 120.0, (i % rows) * 120.0
        lines += [
            "[[vehicles]]",
            f"id = {i + 1}",
            f"position = [{x}, {y}, 3000.0]",
            "speed_mps = 140.0",
            "heading_deg = 0.0",
        ]
    return parse_scenario("\n".join(lines), source="bench")


def vectorised(n: int, seconds: float, windows: int = 5) -> tuple[float, float, int]:
    """Median and best vehicle-steps/s over ``windows`` windows of ``seconds / windows``.

    Windows, because this machine's two virtual cores are shared with the host: a single
    average mixes in whatever time was stolen meanwhile (reported from ``/proc/stat``)."""
    engine = BatchEngine(ring_scenario(n))
    engine.advance(30)  # past the first delayed samples; compiles (or loads) the kernel
    rates, ticks = [], 0
    for _ in range(windows):
        done, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds / windows or done < 3:
            engine.advance(5)
            done += 5
        rates.append(n * done / (time.perf_counter() - started))
        ticks += done
    return float(np.median(rates)), max(rates), ticks


def per_vehicle_loop(n: int, seconds: float) -> tuple[float, int]:
    """The same maths, one vehicle at a time (the batch engine's state after warm-up)."""
    engine = BatchEngine(ring_scenario(n))
    engine.advance(30)
    sc = engine.scenario
    samples = engine.buffer.gather(np.full(len(engine.receiver), engine.tick - 25), engine.sender)
    by_receiver = [np.flatnonzero(engine.receiver == i) for i in range(n)]
    p0, v0 = sc.reference(engine.tick * engine.dt)
    steps, started = 0, time.perf_counter()
    state = engine.state.copy()
    while True:
        for i in range(n):
            links = by_receiver[i]
            one = state[i : i + 1]
            neighbours = NeighbourSamples(
                np.zeros(len(links), dtype=np.int64), samples[links, :3], samples[links, 3:],
                engine.offsets[engine.sender[links]], np.ones(len(links)), np.ones(len(links)),
                np.full(len(links), 0.5),
            )  # fmt: skip
            out = formation_law(
                one[:, :3], velocity(one), engine.offsets[i : i + 1], p0, v0, engine.u0, neighbours,
                sc.gains, engine.obstacle_c, engine.obstacle_r,
            )  # fmt: skip
            inputs = invert(out.u, one, sc.airframe).inputs
            state[i : i + 1] = step(one, inputs, engine.dt, sc.airframe, sc.physics_substeps)
            steps += 1
            if time.perf_counter() - started > seconds and steps >= min(n, 50):
                return steps / (time.perf_counter() - started), steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench/results/batch.json")
    parser.add_argument("--sizes", default="3,100,1000,10000")
    parser.add_argument("--seconds", type=float, default=5.0, help="measuring time per figure")
    args = parser.parse_args()
    rows = []
    print(
        f"{'N':>7} {'batch engine steps/s':>21} {'(best window)':>14} {'per-vehicle loop':>17} {'speed-up':>9}"
    )
    steal0 = cpu_steal()
    for n in (int(s) for s in args.sizes.split(",")):
        fast, best, ticks = vectorised(n, args.seconds)
        slow, steps = per_vehicle_loop(n, min(args.seconds, 2.0))
        rows.append({"n": n, "vectorised_vehicle_steps_per_s": fast, "best_window_vehicle_steps_per_s": best,
                     "ticks": ticks, "per_vehicle_loop_vehicle_steps_per_s": slow, "loop_steps": steps,
                     "speedup": fast / slow})  # fmt: skip
        print(f"{n:>7} {fast:>21,.0f} {best:>14,.0f} {slow:>17,.0f} {fast / slow:>8.0f}x")
    steal1 = cpu_steal()
    stolen = stolen_fraction(steal0, steal1)
    print(f"CPU time stolen by the host during the run: {stolen:.1%}")
    result = {
        "benchmark": "batch", "unit": "vehicle control ticks per second (2 RK4 sub-steps each)",
        "figure": "median of 5 windows", "cpu_stolen_fraction": stolen, "numba_threads": numba.get_num_threads(),
        "target_at_10000": 1_000_000, "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
        "numpy": np.__version__, "processor": platform.machine()}, "results": rows,
    }  # fmt: skip
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
