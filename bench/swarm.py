"""Swarm engine pacing: lockstep speed, and real-time runs at a speed factor.

Flies paper-fig3 (shortened) as separate processes and prints, per mode, the simulated
seconds per wall second and the deadline misses the clock counted; writes JSON.

    python bench/swarm.py [--duration 40] [--speeds 1,5,10] [--out bench/results/swarm.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from uavlink.engines.swarm import SwarmOptions, run_swarm
from uavlink.scenario import load_scenario


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--speeds", default="1,5,10")
    parser.add_argument("--out", default="bench/results/swarm.json")
    args = parser.parse_args()
    scenario = load_scenario("paper-fig3").replace(duration_s=args.duration)
    rows = []
    modes = [("lockstep", None)] + [("realtime", float(s)) for s in args.speeds.split(",")]
    print(
        f"{'mode':>10} {'speed':>6} {'ticks':>6} {'clock wall s':>12} {'sim s / wall s':>15} {'misses':>7}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for mode, speed in modes:
            options = SwarmOptions(
                scenario_ref="paper-fig3", realtime=mode == "realtime", speed=speed or 1.0
            )
            result = run_swarm(scenario, Path(tmp) / f"{mode}-{speed}.mcap", options)
            rate = args.duration / result.clock.wall_s
            rows.append({"mode": mode, "speed": speed, "ticks": result.ticks, "clock_wall_s": result.clock.wall_s,
                         "sim_per_wall": rate, "deadline_misses": result.clock.deadline_misses})  # fmt: skip
            print(
                f"{mode:>10} {speed or '-':>6} {result.ticks:>6} {result.clock.wall_s:>12.2f} {rate:>15.2f} {result.clock.deadline_misses:>7}"
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "benchmark": "swarm",
                "scenario": "paper-fig3",
                "duration_s": args.duration,
                "results": rows,
            },
            indent=2,
        )
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
