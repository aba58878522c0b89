"""The two flights of ``uavlink run``: the batch engine in this process, or the swarm of
processes (docs/swarm.md), each giving what the run's summary and exit status need."""

from __future__ import annotations

import argparse
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uavlink.errors import UserError
from uavlink.scenario import Scenario, load_scenario

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

    from uavlink.engines.swarm import SwarmHandles, SwarmResult
    from uavlink.log.run_data import RunData

__all__ = ["Flight", "SwarmFlight", "fly_batch", "fly_swarm"]

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class SwarmFlight:
    """The swarm options ``uavlink run`` checked from its command line: the lockstep window,
    the external agents' vehicles, the GCS addresses, the router's options (with the host
    plan, or None on one host) and the signing key."""

    window: int
    external: tuple[int, ...]
    gcs: tuple[str, ...]
    router: dict[str, Any]
    plan: Any
    signing_key: bytes | None


@dataclass
class Flight:
    """What one engine's flight leaves for the summary: its one-line account, the summary's
    fields so far, the problems that make the exit status 1, what the batch engine kept of its
    log (for the report) and the last output of children that did not exit 0."""

    flown: str
    summary: dict[str, Any]
    problems: list[str] = field(default_factory=list)
    kept: RunData | None = None
    tails: dict[str, str] = field(default_factory=dict)


def fly_batch(
    args: argparse.Namespace,
    scenario: Scenario,
    log_path: Path,
    log_every: int,
    on_progress: ProgressCallback,
    err: Console,
) -> Flight:
    """Fly ``scenario`` in this process with the batch engine, logging to ``log_path``."""
    from uavlink.control import compiled
    from uavlink.engines.batch import run_batch

    if not compiled.is_cached() and not args.quiet:
        err.print(
            "compiling the batch engine (once per install or change of its maths, about 10 s)"
        )
    try:
        result = run_batch(
            scenario, str(log_path), progress=on_progress, swarm=args.swarm, log_every=log_every,
            mavlink=args.mavlink,
        )  # fmt: skip
    except OSError as exc:
        raise UserError(f"--log {log_path}: {exc.strerror or exc}") from None
    return Flight(
        flown=f"flew {result.ticks} ticks in {result.wall_s:.1f} s wall time",
        summary={
            "ticks": result.ticks,
            "wall_s": result.wall_s,
            "processes": {},
            "lost": [],
        },
        kept=result.run,
    )


def _announcer(
    args: argparse.Namespace, external: tuple[int, ...], plan: Any, progress: Progress
) -> Callable[[int, SwarmHandles], None]:
    """The swarm's hook that prints, once every process is started, where the swarm is: its
    router and credentials, the Foxglove address, and where to fly each external agent's vehicle."""
    address = plan.address if plan is not None else "127.0.0.1"

    def announce(tick: int, handles: SwarmHandles) -> None:
        if tick != -1:  # once, when every process is started
            return
        endpoint = handles.zenoh_endpoint
        guests = handles.guest_endpoint or endpoint  # the guest gateway (docs/security.md)
        lines = [
            f"swarm {handles.swarm} on router {endpoint}"
            + (f" (host {args.host} of {args.hosts})" if args.host else ""),
            # The router takes only the run's credentials (docs/security.md).
            f"watch with --zenoh-config {handles.access.client_config('guest', guests)};"
            f" command with --zenoh-config {handles.access.client_config('operator', endpoint)}",
        ]
        if args.foxglove is not None:
            unpaced = args.speed is None and not args.realtime  # (over in seconds)
            lines.append(
                f"Foxglove: open a connection to ws://127.0.0.1:{args.foxglove}"
                " (Foxglove WebSocket)"
                + (" (unpaced: --speed 1 flies it at the wall clock)" if unpaced else "")
            )
        lines += [
            f"vehicle {i} has no uavlink agent: fly it over MAVLink at"
            f" udp:{address}:{handles.port_base + i} (pymavlink: udpout:{address}:{handles.port_base + i})"
            for i in external
            if plan is None or i in plan.vehicles  # (each host names its own)
        ]
        for line in lines:
            progress.console.print(line, markup=False, highlight=False, soft_wrap=True)

    return announce


def _swarm_problems(swarm: SwarmResult, log_path: Path) -> list[str]:
    """What makes a swarm run's exit status 1, one line each."""
    problems = []
    if swarm.failure is not None:
        problems.append(f"the run ended early: {swarm.failure}")
    if swarm.recorder_died:
        problems.append(f"the recorder died: {log_path} holds what it wrote before")
    if swarm.lost:
        problems.append(f"lost participants: {', '.join(swarm.lost)}")
    late = [] if swarm.lost else swarm.clock.flown_without_input()  # (a loss explains them)
    if late:  # lockstep flown on without an input: not the run its scenario and seed make
        problems.append(f"not a clean deterministic run: {'; '.join(late)}")
    stray = {
        name: code
        for name, code in swarm.failed.items()
        if not any(entry.startswith(name.replace("-", " ") + " ") for entry in swarm.lost)
        and not (swarm.failure or "").startswith(f"{name} ")
    }
    if stray:
        problems.append(
            "processes that did not exit 0: "
            + ", ".join(f"{name} ({code})" for name, code in stray.items())
        )
    return problems


def denials_text(denied: dict[str, int]) -> str:
    """``guest puts denied: 21 (_flush/* 8, clock 1, …); guest liveliness_tokens denied: 1
    (alive/*)``: the guest gateway's counts (docs/security.md "Denials are counted"), by
    role and message, each with its key kinds, most first."""
    groups: dict[tuple[str, str], dict[str, int]] = {}
    for entry, n in denied.items():
        role, message, kind = [*entry.split(" ", 2), "", ""][:3]
        groups.setdefault((role, message), {})[kind] = n
    parts = []
    for (role, message), kinds in sorted(groups.items(), key=lambda g: -sum(g[1].values())):
        ranked = sorted(kinds.items(), key=lambda item: (-item[1], item[0]))
        detail = ", ".join(k if len(ranked) == 1 else f"{k} {n}" for k, n in ranked[:8])
        more = ", …" if len(ranked) > 8 else ""
        parts.append(f"{role} {message}s denied: {sum(kinds.values())} ({detail}{more})")
    return "; ".join(parts)


def _swarm_flown(swarm: SwarmResult, host: str | None, scenario: Scenario) -> str:
    """The one line that says how the swarm flew."""
    on_host = f" on host {host}" if host else ""
    clock = swarm.clock
    return (
        f"flew {swarm.ticks} ticks in {swarm.wall_s:.1f} s wall time{on_host} as "
        f"{len(swarm.exit_codes) or 2 * len(scenario.vehicles) + 2} processes (swarm {swarm.swarm}; "
        f"{clock.deadline_misses} late answers at the clock"
        + (f"; lost: {', '.join(swarm.lost)}" if swarm.lost else "")
        + (
            f"; the clock ignored {clock.bad_clock_messages} forged clock and"
            f" {clock.bad_done_messages} bad lockstep messages"
            if clock.bad_clock_messages or clock.bad_done_messages
            else ""
        )
        + (f"; {denials_text(swarm.denied)}" if swarm.denied else "")
        + ")"
    )


def fly_swarm(
    args: argparse.Namespace,
    scenario: Scenario,
    log_path: Path,
    log_every: int,
    options: SwarmFlight,
    on_progress: ProgressCallback,
    progress: Progress,
) -> Flight:
    """Fly ``scenario`` as a swarm of processes (this host's share of it, with ``--hosts``)."""
    from uavlink.engines.swarm import SwarmOptions, run_swarm

    external, plan = options.external, options.plan
    with tempfile.TemporaryDirectory(prefix="uavlink-law-") as law_dir:
        scenario_ref = str(args.scenario)
        if scenario.text != load_scenario(args.scenario).text:  # --law: children load this
            scenario_ref = os.path.join(law_dir, f"{scenario.name}.toml")
            with open(scenario_ref, "w", encoding="utf-8") as out:
                out.write(scenario.text)
        swarm_options = SwarmOptions(
            scenario_ref=scenario_ref,
            swarm=args.swarm,
            realtime=args.realtime,
            speed=args.speed,
            seed=args.seed,
            window=options.window,
            vehicles_per_process=args.vehicles_per_process,
            log_rate_hz=None if log_every == 1 else args.log_rate,
            external_agents=external,
            gcs=options.gcs,
            monitor=args.monitor,
            foxglove=args.foxglove,
            gcs_listen=args.gcs_listen,
            **options.router,
            signing_key=options.signing_key,
        )
        announce = _announcer(args, external, plan, progress)
        swarm = run_swarm(scenario, log_path, swarm_options, progress=on_progress, hook=announce)
    clock = swarm.clock
    return Flight(
        flown=_swarm_flown(swarm, args.host, scenario),
        summary={
            "swarm": swarm.swarm,
            "ticks": swarm.ticks,
            "wall_s": round(swarm.wall_s, 3),
            "processes": swarm.exit_codes,
            "lost": swarm.lost,
            "clock_late_answers": clock.deadline_misses,
            "clock_bad_input": {
                "clock": clock.bad_clock_messages,
                "lockstep": clock.bad_done_messages,
            },
            "denied": swarm.denied,
            "failure": swarm.failure,
            "process_logs": None if swarm.process_logs is None else str(swarm.process_logs),
        },
        problems=_swarm_problems(swarm, log_path),
        tails=swarm.tails,
    )
