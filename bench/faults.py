"""What a fault costs a lockstep swarm in wall time: a process killed mid-run, the others
flying on (docs/swarm.md, "Faults").

Each case flies a scenario as real processes (``uavlink.engines.swarm.run_swarm``) and
SIGKILLs some of them from the clock's hook at a tick; it prints the wall time of the
whole run, of the ticks before the kill, and of the stall (from the kill to 50 ticks
later: the time the others spent waiting for those that are gone before they stopped),
and the participants lost. The cases:

- ``agent``: agent 2 of ``paper-fig3`` (its vehicle waits for setpoints, then CRUISE);
- ``vehicle``: vehicle 2 of ``paper-fig3`` (its agent, and the neighbours waiting for the
  states that agent no longer publishes);
- ``packs``: the agent process of 1-4 and the vehicle process of 9-12 of
  ``ring12-v-to-line``, four per process (the suite's
  ``test_a_killed_process_of_several_vehicles_or_agents_takes_only_its_own``).

Writes JSON and reports the CPU time the host took meanwhile (``benchlib``).

    python bench/faults.py [--cases agent,vehicle,packs] [--out bench/results/faults.json]
"""

from __future__ import annotations

import argparse
import shutil
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

from benchlib import cpu_steal, stolen_fraction, write_result

from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.scenario import load_scenario

KILL_TICK = 100
STALL_TICKS = 50  # the stall: from the kill to this many ticks later

CASES: dict[str, tuple[str, float, int, tuple[str, ...]]] = {
    # name: scenario, duration (s), vehicles per process, the children killed
    "agent": ("paper-fig3", 6.0, 1, ("agent-2",)),
    "vehicle": ("paper-fig3", 6.0, 1, ("vehicle-2",)),
    "packs": ("ring12-v-to-line", 6.0, 4, ("agents-1-4", "vehicles-9-12")),
}


def fly(name: str, folder: Path) -> dict[str, Any]:
    scenario_name, duration, per_process, killed = CASES[name]
    scenario = load_scenario(scenario_name).replace(duration_s=duration)
    at: dict[int, float] = {}

    def hook(tick: int, handles: SwarmHandles) -> None:
        at[tick] = time.monotonic()
        if tick == KILL_TICK:
            for child in killed:
                handles.children[child].signal(signal.SIGKILL)

    started = time.monotonic()
    result = run_swarm(
        scenario,
        folder / f"{name}.mcap",
        SwarmOptions(scenario_ref=scenario_name, vehicles_per_process=per_process),
        hook=hook,
    )
    wall = time.monotonic() - started
    if result.process_logs is not None:  # (kept after a fault; the figures are all we keep)
        shutil.rmtree(result.process_logs, ignore_errors=True)
    return {
        "scenario": scenario_name,
        "killed": list(killed),
        "ticks": result.ticks,
        "wall_s": wall,
        "before_kill_s": at[KILL_TICK] - at[0],
        "stall_s": at[KILL_TICK + STALL_TICKS] - at[KILL_TICK],
        "lost": sorted(" ".join(entry.split()[:2]) for entry in result.lost),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(CASES), help="which faults to fly")
    parser.add_argument("--out", default="bench/results/faults.json")
    args = parser.parse_args()
    steal0 = cpu_steal()
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-faults-") as tmp:
        for name in args.cases.split(","):
            figures = results[name] = fly(name, Path(tmp))
            print(
                f"{name:8s} kill {', '.join(figures['killed'])} at tick {KILL_TICK}:"
                f" run {figures['wall_s']:.1f} s, ticks 0-{KILL_TICK} {figures['before_kill_s']:.1f} s,"
                f" the next {STALL_TICKS} ticks {figures['stall_s']:.1f} s;"
                f" lost {len(figures['lost'])}"
            )
    stolen = stolen_fraction(steal0, cpu_steal())
    print(f"host CPU steal meanwhile: {100 * stolen:.1f} %")
    write_result(args.out, {"cases": results, "host_cpu_steal": stolen})


if __name__ == "__main__":
    main()
