"""Swarm engine speed and scale: N = 3 … 100 as real processes, lockstep and real time.

For each N (3 is ``paper-fig3``; the others a ring with ``collision_scope = "all"`` and the
swarm issue's delay, τ(t) a sinusoid in [0.3, 0.7] s with 5 % loss, or with
``--constant-delay`` a constant 0.5 s) it flies
the swarm in lockstep with its full log and prints: the simulated seconds per wall second of
the tick phase (the clock's first tick to its last) and of the whole command (launch to
exit), the CPU time per vehicle-tick over the tick phase (every process, this one's router
and clock included; the whole command's CPU is in the JSON), the start-up time (launch to
tick 0) and the peak RSS per process and in total (the sum of each process's peak,
``VmHWM``, this process included), and the CPU per vehicle-tick of each role (agents,
vehicles, recorder, ground station, this process) and how much of it Zenoh's own threads
took (by their names in ``/proc/<pid>/task``: its ``app``, ``acc``, ``tx``, ``rx`` and
``net`` pools; the rest is the process's own threads, Python's). In real time (``--realtime-sizes``, at
``--speed``) it adds the share of late participant-ticks (the clock's count over ticks ×
participants) and the state-exchange latency: from the clock's tick ``k`` to vehicle
``j``'s ``state`` of tick ``k``, both seen by a subscriber in this process (median, p99).
Writes JSON and reports the CPU time the host took meanwhile (``benchlib``).

    python bench/swarm.py [--sizes 3,6,12,24,48,100] [--realtime-sizes 3,24] [--speed 5]
                          [--vehicles-per-process auto,1] [--duration S]
                          [--against DIR [--pairs 3]] [--out bench/results/swarm.json]

``--against DIR`` flies another checkout of uavlink (its own ``bench/swarm.py`` and
library) in turns with this one, ``--pairs`` times (DIR first, then this one), each run a
process of its own with the same options, and prints each pair's ratios, this / DIR: of
the tick phase's speed, and of the CPU per vehicle-tick in all and per role, and each
role's share of the swarm's CPU in both. The machine's speed drifts by tens of per cent
within minutes and moves every role alike, so only pairs compare two builds, and a change
to one role shows best in its share.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import VARYING_DELAY, cpu_steal, ring_text, stolen_fraction, write_result

from uavlink.bus.keys import key
from uavlink.bus.messages import Clock, State, decode
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm, vehicles_per_process
from uavlink.scenario import Scenario, load_scenario, parse_scenario

# simulated seconds flown per size: enough ticks for a steady figure, bounded wall time
DEFAULT_DURATION_S = {3: 40.0, 6: 20.0, 12: 20.0, 24: 10.0, 48: 6.0, 100: 4.0}


# Zenoh's runtime threads (its "app", "acc", "tx", "rx" and "net" pools), by their names;
# the rest of a process's CPU is its own threads' (Python's, and the native code they call)
_ZENOH_THREAD = re.compile(r"(app|acc|tx|rx|net)-\d+")


def _cpu_ticks(stat: Path) -> int:
    """User + system clock ticks of a process or thread, from its ``stat`` file."""
    fields = stat.read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def _proc_figures(pid: int) -> tuple[float, int] | None:
    """(CPU seconds, peak RSS bytes) of a live process, from /proc."""
    try:
        cpu = _cpu_ticks(Path(f"/proc/{pid}/stat")) / os.sysconf("SC_CLK_TCK")
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    hwm = next((line for line in status.splitlines() if line.startswith("VmHWM:")), "VmHWM: 0 kB")
    return cpu, int(hwm.split()[1]) * 1024


def _zenoh_threads_cpu(pid: int) -> float:
    """CPU seconds of a live process's Zenoh threads so far, from /proc/<pid>/task."""
    total = 0
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            if _ZENOH_THREAD.fullmatch((task / "comm").read_text().strip()):
                total += _cpu_ticks(task / "stat")
        except OSError:  # (a thread that ended meanwhile)
            continue
    return total / os.sysconf("SC_CLK_TCK")


@dataclass
class Watch:
    """What the run's hook sees: the wall time of tick 0, and every process's /proc figures
    (this one's too: the router and the clock) at tick 0, every 50 ticks and the last; its
    Zenoh threads' CPU at tick 0 and the last (a read of every thread: not more often)."""

    started: float
    last_tick: int
    first_tick_at: float | None = None
    at_first: dict[str, tuple[float, int]] = field(default_factory=dict)
    figures: dict[str, tuple[float, int]] = field(default_factory=dict)
    zenoh_at: dict[int, dict[str, float]] = field(default_factory=dict)  # tick → process → s

    def __call__(self, tick: int, handles: SwarmHandles) -> None:
        if tick < 0 or (tick % 50 and tick != self.last_tick):
            return
        if tick == 0:
            self.first_tick_at = time.perf_counter()
        pids = {name: child.pid for name, child in handles.children.items()}
        for name, pid in {**pids, "launcher (router, clock)": os.getpid()}.items():
            got = _proc_figures(pid)
            if got is not None:
                self.figures[name] = got
                if tick == 0:
                    self.at_first[name] = got
                if tick in (0, self.last_tick):
                    self.zenoh_at.setdefault(tick, {})[name] = _zenoh_threads_cpu(pid)

    def tick_phase_cpu_s(self) -> float:
        """CPU seconds of every process from tick 0 to the last tick."""
        return sum(
            cpu - self.at_first[name][0]
            for name, (cpu, _) in self.figures.items()
            if name in self.at_first
        )

    def tick_phase_zenoh_cpu_s(self) -> dict[str, float]:
        """Per process alive at both, the CPU seconds of its Zenoh threads from tick 0 to the
        last tick."""
        first, last = self.zenoh_at.get(0, {}), self.zenoh_at.get(self.last_tick, {})
        return {name: last[name] - first[name] for name in first if name in last}


class ExchangeLatency:
    """Wall time from the clock's tick ``k`` to each vehicle's ``state`` of tick ``k``."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.tick_at: dict[int, float] = {}
        self.latencies: list[float] = []
        self._subs: list[Any] = []

    def attach(self, session: Any, swarm: str) -> None:
        self._subs = [
            session.declare_subscriber(key(swarm, "clock"), self._on_clock),
            session.declare_subscriber(key(swarm, "vehicle/*/state"), self._on_state),
        ]

    def _on_clock(self, sample: Any) -> None:
        now = time.perf_counter()
        tick = decode(sample.payload.to_bytes(), Clock)
        with self.lock:
            self.tick_at.setdefault(tick.tick, now)

    def _on_state(self, sample: Any) -> None:
        now = time.perf_counter()
        state = decode(sample.payload.to_bytes(), State)
        with self.lock:
            at = self.tick_at.get(state.seq)
            if at is not None:
                self.latencies.append(now - at)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def fly(
    n: int,
    scenario: Scenario,
    ref: str,
    folder: Path,
    realtime: bool,
    speed: float,
    per_process: int | None = None,
) -> dict[str, Any]:
    usage0 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    watch = Watch(started, scenario.ticks)
    latency = ExchangeLatency()

    def hook(tick: int, handles: SwarmHandles) -> None:
        if tick == -1 and realtime:
            latency.attach(handles.session, handles.swarm)
        watch(tick, handles)

    options = SwarmOptions(
        scenario_ref=ref,
        realtime=realtime,
        speed=speed if realtime else None,
        vehicles_per_process=per_process,
    )
    result = run_swarm(
        scenario, folder / f"n{n}-{'rt' if realtime else 'ls'}.mcap", options, hook=hook
    )
    k = vehicles_per_process(scenario, per_process)
    whole_s = time.perf_counter() - started
    latency.close()
    usage1 = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = sum(u1.ru_utime + u1.ru_stime - u0.ru_utime - u0.ru_stime
                for u0, u1 in zip(usage0, usage1, strict=True))  # fmt: skip
    tick_cpu_s = watch.tick_phase_cpu_s()
    sim_s = result.ticks * scenario.period_ms / 1000.0
    participants = 2 * n + 1
    peaks = {name: rss for name, (_, rss) in watch.figures.items()}
    row: dict[str, Any] = {
        "n": n, "mode": "realtime" if realtime else "lockstep", "speed": speed if realtime else None,
        "vehicles_per_process": k, "processes": len(result.exit_codes),
        "ticks": result.ticks, "clean": result.clean, "tick_phase_wall_s": result.clock.wall_s,
        "whole_wall_s": whole_s, "tick_phase_rtf": sim_s / max(result.clock.wall_s, 1e-9),
        "whole_rtf": sim_s / whole_s,
        "startup_s": (watch.first_tick_at or started) - started,
        "cpu_s_whole": cpu_s, "cpu_s_tick_phase": tick_cpu_s,
        "cpu_ms_per_vehicle_tick": 1000.0 * tick_cpu_s / max(1, n * result.ticks),
        "cpu_s_by_process_tick_phase": {
            name: cpu - watch.at_first[name][0] for name, (cpu, _) in watch.figures.items() if name in watch.at_first
        },
        "zenoh_threads_cpu_s_by_process_tick_phase": watch.tick_phase_zenoh_cpu_s(),
        "peak_rss_mb_by_process": {name: rss / 2**20 for name, rss in peaks.items()},
        "peak_rss_mb_max": max(peaks.values(), default=0) / 2**20,
        "peak_rss_mb_total": sum(peaks.values()) / 2**20,
        "late_participant_ticks": result.clock.deadline_misses,
        # ticks 0 … final: each can be late once per participant
        "late_share": result.clock.deadline_misses / max(1, participants * (result.ticks + 1)),
    }  # fmt: skip
    if realtime and latency.latencies:
        lat = np.array(latency.latencies) * 1000.0
        row["exchange_latency_ms"] = {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)), "samples": len(lat)}  # fmt: skip
    return row


def role_of(process: str) -> str:
    """The role of a process by its name: ``agents-1-6`` → ``agent``, ``vehicle-3`` →
    ``vehicle``; the recorder, the ground station and this process by their own names."""
    head = process.split("-", maxsplit=1)[0]
    return {"agents": "agent", "vehicles": "vehicle"}.get(head, head)


def role_cpu_ms(
    row: dict[str, Any], column: str = "cpu_s_by_process_tick_phase"
) -> dict[str, float]:
    """CPU ms per vehicle-tick of the tick phase, per role (the per-role table); of Zenoh's
    threads only with ``column="zenoh_threads_cpu_s_by_process_tick_phase"``."""
    ticks = max(1, row["n"] * row["ticks"])
    out: dict[str, float] = {}
    for name, cpu_s in row[column].items():
        role = role_of(name)
        out[role] = out.get(role, 0.0) + 1000.0 * cpu_s / ticks
    return dict(sorted(out.items(), key=lambda item: -item[1]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="3,6,12,24,48,100", help="swarm sizes in lockstep")
    parser.add_argument("--realtime-sizes", default="3,24", help="sizes also flown in real time")
    parser.add_argument("--speed", type=float, default=5.0, help="real-time speed factor")
    parser.add_argument("--duration", type=float, help="simulated seconds for every size")
    parser.add_argument(
        "--vehicles-per-process", default="auto", metavar="K[,K...]",
        help="vehicles (and agents) per process, 'auto' the engine's choice; several: each size"
        " flown with each (default auto)",
    )  # fmt: skip
    parser.add_argument(
        "--constant-delay", action="store_true",
        help="the rings with a constant 0.5 s delay (default: the swarm issue's, a sinusoid in [0.3, 0.7] s with 5 %% loss)",
    )  # fmt: skip
    parser.add_argument("--against", type=Path, help="another checkout, flown in turns")
    parser.add_argument("--pairs", type=int, default=3, help="runs of each build (--against)")
    parser.add_argument("--out", default="bench/results/swarm.json")
    args = parser.parse_args()
    if args.against is not None:
        return fly_pairs(args)
    packings = [None if k == "auto" else int(k) for k in args.vehicles_per_process.split(",")]
    runs = [(int(s), False, k) for s in args.sizes.split(",") if s for k in packings] + [
        (int(s), True, k) for s in args.realtime_sizes.split(",") if s for k in packings
    ]
    print(f"{'N':>4} {'K':>3} {'mode':>9} {'ticks':>6} {'tick RTF':>9} {'whole RTF':>10} {'start s':>8} "
          f"{'CPU ms/veh-tick':>16} {'RSS max MB':>11} {'RSS sum MB':>11} {'late':>7} {'latency ms':>14}")  # fmt: skip
    rows = []
    steal0 = cpu_steal()
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-swarm-") as tmp:
        folder = Path(tmp)
        for n, realtime, per_process in runs:
            duration = args.duration or DEFAULT_DURATION_S.get(n, 4.0)
            if n == 3:
                scenario, ref = (
                    load_scenario("paper-fig3").replace(duration_s=duration),
                    "paper-fig3",
                )
            else:
                path = folder / f"ring{n}.toml"
                path.write_text(
                    ring_text(n, duration, *([] if args.constant_delay else [VARYING_DELAY]))
                )
                scenario, ref = parse_scenario(path.read_text(), source=str(path)), str(path)
            row = fly(n, scenario, ref, folder, realtime, args.speed, per_process)
            rows.append(row)
            lat = row.get("exchange_latency_ms")
            lat_text = f"{lat['median']:.1f} / {lat['p99']:.1f}" if lat else "-"
            print(f"{n:>4} {row['vehicles_per_process']:>3} {row['mode']:>9} {row['ticks']:>6} {row['tick_phase_rtf']:>9.2f} {row['whole_rtf']:>10.2f} "
                  f"{row['startup_s']:>8.1f} {row['cpu_ms_per_vehicle_tick']:>16.2f} {row['peak_rss_mb_max']:>11.0f} "
                  f"{row['peak_rss_mb_total']:>11.0f} {row['late_share']:>7.1%} {lat_text:>14}", flush=True)  # fmt: skip
            row["cpu_ms_per_vehicle_tick_by_role"] = roles = role_cpu_ms(row)
            print("      CPU ms per vehicle-tick by role: "
                  + ", ".join(f"{role} {ms:.3f}" for role, ms in roles.items()), flush=True)  # fmt: skip
            zenoh = role_cpu_ms(row, "zenoh_threads_cpu_s_by_process_tick_phase")
            row["zenoh_threads_cpu_ms_per_vehicle_tick_by_role"] = zenoh
            print("      of it in Zenoh's threads: "
                  + ", ".join(f"{role} {zenoh.get(role, 0.0):.3f}" for role in roles), flush=True)  # fmt: skip
    stolen = stolen_fraction(steal0, cpu_steal())
    print(f"CPU time stolen by the host during the run: {stolen:.1%}")
    write_result(args.out, {
        "benchmark": "swarm", "unit": "simulated s per wall s; CPU ms per vehicle-tick",
        "cpu_stolen_fraction": stolen, "cpus": os.cpu_count(), "results": rows,
    })  # fmt: skip
    return 0


def _without(argv: list[str], options: tuple[str, ...]) -> list[str]:
    """``argv`` less ``options`` and their values (``--x V`` or ``--x=V``)."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in options:
            skip = True
        elif not arg.startswith(tuple(f"{o}=" for o in options)):
            out.append(arg)
    return out


def role_shares(row: dict[str, Any]) -> dict[str, float]:
    """Each role's share of the CPU of all the swarm's processes in a result row."""
    roles = row["cpu_ms_per_vehicle_tick_by_role"]
    total = sum(roles.values())
    return {role: ms / total for role, ms in roles.items()} if total > 0 else {}


def fly_pairs(args: argparse.Namespace) -> int:
    """``--against``: both builds' runs in turns, and each pair's ratios."""
    here = Path(__file__).resolve().parents[1]
    sides = {"against": args.against.resolve(), "this": here}
    passed = _without(sys.argv[1:], ("--against", "--pairs", "--out"))
    out: dict[str, list[dict[str, Any]]] = {side: [] for side in sides}
    steal0 = cpu_steal()
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-pairs-") as tmp:
        for pair in range(args.pairs):
            for side, checkout in sides.items():
                result = Path(tmp) / f"{side}-{pair}.json"
                print(f"--- pair {pair + 1}, {side}: {checkout}", flush=True)
                env = {**os.environ, "PYTHONPATH": str(checkout)}
                subprocess.run(
                    [sys.executable, str(checkout / "bench" / "swarm.py"), *passed, "--out", str(result)],
                    env=env, check=True,
                )  # fmt: skip
                out[side].append(json.loads(result.read_text())["results"])
            for old, new in zip(out["against"][-1], out["this"][-1], strict=True):
                roles = new["cpu_ms_per_vehicle_tick_by_role"]
                per_role = ", ".join(
                    f"{role} {ms / old['cpu_ms_per_vehicle_tick_by_role'][role]:.2f}"
                    for role, ms in roles.items()
                    if old["cpu_ms_per_vehicle_tick_by_role"].get(role)
                )
                print(f"pair {pair + 1} N = {new['n']} {new['mode']}: this / against: tick phase "
                      f"{new['tick_phase_rtf'] / old['tick_phase_rtf']:.2f}, CPU per vehicle-tick "
                      f"{new['cpu_ms_per_vehicle_tick'] / old['cpu_ms_per_vehicle_tick']:.2f} "
                      f"({per_role})", flush=True)  # fmt: skip
                # A role's share of the swarm's CPU: the machine's speed, which drifts by
                # tens of per cent between runs here and moves every role alike, cancels.
                shares, old_shares = role_shares(new), role_shares(old)
                print("    share of the swarm's CPU, this / against: " + ", ".join(
                    f"{role} {share:.3f} / {old_shares[role]:.3f}"
                    for role, share in shares.items() if role in old_shares
                ), flush=True)  # fmt: skip
    stolen = stolen_fraction(steal0, cpu_steal())
    print(f"CPU time stolen by the host during the runs: {stolen:.1%}")
    write_result(args.out, {
        "benchmark": "swarm pairs", "against": str(sides["against"]), "this": str(here),
        "cpu_stolen_fraction": stolen, "runs": out,
    })  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
