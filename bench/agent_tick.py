"""An agent process's tick without its I/O: per agent-tick, the CPU of the delay rule, the
step (the samples gathered, the law, the inversion, the setpoint, the payloads built) and
the payloads' encoding, for all N agents of a swarm in one process (``plan_agents`` and
``step_agents`` over them, as ``vehicles/agent_loop`` calls them).

N = 3 is ``paper-fig3``; the others are the rings of ``bench/swarm.py`` (``collision_scope
= "all"``, τ(t) a sinusoid in [0.3, 0.7] s with 5 % loss). Every agent is fed its
neighbours' samples of each tick (a smooth made-up flight), so nothing waits; the first 20
ticks are not timed. Each size runs in a process of its own. Prints a table, writes JSON.

    python bench/agent_tick.py [--sizes 3,24,100] [--ticks 1500] [--rounds 3]
                               [--against DIR] [--out bench/results/agent_tick.json]

``--against DIR`` times another checkout (or export) of uavlink too, round by round in
turns with this one (A B A B …), and prints the ratio of each pair: the machine's speed
drifts by tens of per cent within minutes, so only pairs compare two builds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchlib import VARYING_DELAY, cpu_steal, ring_text, stolen_fraction, write_result

HERE = Path(__file__).resolve().parent
WARM_TICKS = 20


def measure(n: int, ticks: int) -> dict[str, float]:
    """µs of CPU per agent-tick of the plan, the step and the encoding, N agents at once."""
    import numpy as np

    from uavlink.bus.messages import encode
    from uavlink.control.agent_batch import plan_agents, step_agents
    from uavlink.control.agent_tick import AgentCore, SampleStore
    from uavlink.operator.commands import scheduled_commands
    from uavlink.scenario import load_scenario, parse_scenario

    if n == 3:
        scenario = load_scenario("paper-fig3")
    else:
        scenario = parse_scenario(ring_text(n, ticks * 0.02, VARYING_DELAY))
    ids = scenario.vehicle_ids
    store = SampleStore()
    cores = [AgentCore(scenario, i, scenario.airframe, store) for i in ids]
    for core in cores:
        for command in scheduled_commands(scenario):
            core.add_command(command)
    start = np.array([[300.0 * (k % 5), 300.0 * (k // 5), 3000.0] for k in range(len(ids))])

    def own(k: int, tick: int) -> tuple[list[float], list[float]]:
        p = start[k] + [3.0 * tick, 0.0, 0.0] + np.sin(tick * 0.01 + k)
        v = np.array([150.0, 0.0, 0.0]) + np.cos(tick * 0.01 + k)
        return p.tolist(), v.tolist()

    spent = {"plan": 0.0, "step": 0.0, "encode": 0.0}
    clock = time.process_time
    for tick in range(ticks):
        states = [own(k, tick) for k in range(len(ids))]
        for sysid, (p, v) in zip(ids, states, strict=True):
            store.add(sysid, tick, p, v)
        t0 = clock()
        plan_agents(cores, tick)
        t1 = clock()
        results = step_agents([(c, tick, p, v) for c, (p, v) in zip(cores, states, strict=True)])
        t2 = clock()
        for result in results:
            if result is not None:
                encode(result.control)
                encode(result.link)
        t3 = clock()
        if tick >= WARM_TICKS:
            spent["plan"] += t1 - t0
            spent["step"] += t2 - t1
            spent["encode"] += t3 - t2
    per = 1e6 / ((ticks - WARM_TICKS) * len(ids))
    figures = {part: s * per for part, s in spent.items()}
    figures["total"] = sum(figures.values())
    return figures


def run_child(checkout: Path, n: int, ticks: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(checkout), "NUMBA_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(HERE / "agent_tick.py"), "--child", str(n), str(ticks)],
        env=env, capture_output=True, text=True, check=True, cwd=checkout,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="3,24,100")
    parser.add_argument("--ticks", type=int, default=1500, help="ticks per size (default 1500)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--against", type=Path, help="another checkout, timed in turns")
    parser.add_argument("--out", default=str(HERE / "results" / "agent_tick.json"))
    parser.add_argument("--child", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(*args.child)))
        return 0
    sizes = [int(s) for s in args.sizes.split(",")]
    sides = {"this": HERE.parent}
    if args.against is not None:
        sides["against"] = args.against.resolve()
    runs: list[dict[str, Any]] = []
    before = cpu_steal()
    for r in range(args.rounds):
        for n in sizes:
            ticks = max(WARM_TICKS + 50, args.ticks * 24 // max(n, 24))
            for side, checkout in sides.items():
                figures = run_child(checkout, n, ticks)
                runs.append({"round": r, "n": n, "side": side, "ticks": ticks, **figures})
                print(
                    f"round {r} N={n:3d} {side:7s} µs per agent-tick: plan {figures['plan']:6.1f}"
                    f"  step {figures['step']:6.1f}  encode {figures['encode']:5.1f}"
                    f"  total {figures['total']:6.1f}",
                    flush=True,
                )
            if "against" in sides:
                this, other = runs[-2]["total"], runs[-1]["total"]
                print(f"round {r} N={n:3d} this / against: {this / other:.2f}", flush=True)
    stolen = stolen_fraction(before, cpu_steal())
    print(f"CPU time stolen by the host during the run: {stolen:.1%}")
    write_result(
        args.out,
        {
            "benchmark": "agent_tick",
            "unit": "µs of CPU per agent-tick",
            "cpu_stolen_fraction": stolen,
            "sides": {k: str(v) for k, v in sides.items()},
            "runs": runs,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
