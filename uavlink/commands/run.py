"""``uavlink run [SCENARIO]``: fly a scenario, record it to MCAP, print a summary and the log."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from uavlink.errors import UserError
from uavlink.scenario import DEFAULT_SCENARIO, Scenario, load_scenario

ENGINES = ("swarm", "batch")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", nargs="?", default=DEFAULT_SCENARIO,
        help=f"a bundled scenario name (see `uavlink scenarios`) or a TOML file (default {DEFAULT_SCENARIO})",
    )  # fmt: skip
    parser.add_argument(
        "--engine", choices=ENGINES, default="swarm",
        help="swarm: one process per vehicle and agent over MAVLink and Zenoh (default); batch: all in one process",
    )  # fmt: skip
    parser.add_argument(
        "--log", metavar="PATH", help="MCAP log to write (default logs/<scenario>-<time>.mcap)"
    )
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="override the scenario's duration (s)"
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="swarm engine: pace by the wall clock instead of lockstep",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="with --realtime: X times the wall clock (default 1)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def apply_overrides(scenario: Scenario, seed: int | None, duration: float | None) -> Scenario:
    if seed is not None:
        if seed < 0:
            raise UserError(f"--seed must not be negative, got {seed}")
        scenario = scenario.replace(seed=seed)
    if duration is not None:
        if not duration >= scenario.control_period_s:
            raise UserError(
                f"--duration must be at least one control period ({scenario.control_period_s:g} s)"
            )
        scenario = scenario.replace(duration_s=duration)
    return scenario


def default_log_path(scenario: Scenario) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("logs") / f"{scenario.name}-{stamp}.mcap"


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from uavlink.batch import run_batch
    from uavlink.commands.summary import print_summary
    from uavlink.report import compute_report, load_run

    scenario = apply_overrides(load_scenario(args.scenario), args.seed, args.duration)
    err = Console(stderr=True)
    for warning in scenario.warnings:
        err.print(f"[yellow]warning:[/yellow] {scenario.source}: {warning}")
    log_path = Path(args.log) if args.log else default_log_path(scenario)
    status = 0
    if log_path.exists() and log_path.is_dir():
        raise UserError(f"--log {log_path}: is a directory")
    try:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--log {log_path}: {exc.strerror}") from None
    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
        TimeElapsedColumn(), console=err, disable=args.quiet or not err.is_terminal, transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task(f"{scenario.name} ({args.engine})", total=scenario.ticks, sim="")

        def on_progress(tick: int, total: int) -> None:
            t = tick * scenario.control_period_s
            progress.update(task, completed=tick, sim=f"t = {t:6.1f} / {scenario.duration_s:g} s")

        if args.engine == "batch":
            from uavlink import kernels

            if not kernels.is_cached() and not args.quiet:
                err.print(
                    "compiling the batch engine (once per install or change of its maths, about 10 s)"
                )
            try:
                result = run_batch(scenario, str(log_path), progress=on_progress)
            except OSError as exc:
                raise UserError(f"--log {log_path}: {exc.strerror or exc}") from None
            flown = f"flew {result.ticks} ticks in {result.wall_s:.1f} s wall time"
        else:
            from uavlink.swarm import SwarmOptions, run_swarm

            if not args.speed > 0:
                raise UserError(f"--speed must be positive, got {args.speed:g}")
            options = SwarmOptions(
                scenario_ref=str(args.scenario),
                realtime=args.realtime,
                speed=args.speed,
                seed=args.seed,
            )
            swarm = run_swarm(scenario, log_path, options, progress=on_progress)
            if swarm.recorder_died:
                err.print(
                    f"[red]error:[/red] the recorder died during the run: {log_path} holds what it wrote before"
                )
                status = 1
            flown = (
                f"flew {swarm.ticks} ticks in {swarm.wall_s:.1f} s wall time as {2 * len(scenario.vehicles) + 2} processes "
                f"(swarm {swarm.swarm}; {swarm.clock.deadline_misses} deadline misses"
                + (f"; lost: {', '.join(swarm.lost)}" if swarm.lost else "")
                + ")"
            )
    report = compute_report(load_run(log_path))
    print_summary(report, Console())
    print(flown)
    print(f"log: {log_path}")
    sys.stdout.flush()
    return status
