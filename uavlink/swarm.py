"""The swarm engine: every part of a run as its own process, over MAVLink/UDP and Zenoh.

``run_swarm`` hosts a Zenoh router on a free loopback port (so concurrent runs never
meet), allocates the vehicles' UDP ports and a unique swarm name, starts the recorder,
one vehicle and one agent per scenario vehicle and the ground station, then runs the
clock (lockstep by default, real time on request) in this process. On completion, on
Ctrl-C or when something fails it stops every child (no orphans) and closes the log.
"""

from __future__ import annotations

import json
import logging
import secrets
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.bus import ZenohOptions, open_session
from uavlink.errors import UserError
from uavlink.keys import key
from uavlink.lockstep import ClockStats, LockstepClock
from uavlink.procs import Child, free_tcp_port, free_udp_base, stop_all
from uavlink.scenario import Scenario

__all__ = ["SwarmHandles", "SwarmOptions", "SwarmResult", "run_swarm"]

log = logging.getLogger("uavlink.swarm")
ProgressFn = Callable[[int, int], None]


@dataclass
class SwarmHandles:
    """What a run's hook (tests: fault injection) gets at every tick."""

    swarm: str
    port_base: int
    zenoh_endpoint: str
    children: dict[str, Child]
    session: Any


TickHook = Callable[[int, SwarmHandles], None]


@dataclass(frozen=True)
class SwarmOptions:
    scenario_ref: str  # what children load: a bundled name or a TOML path
    realtime: bool = False
    speed: float = 1.0
    seed: int | None = None
    start_timeout_s: float = 90.0
    tick_timeout_s: float = 10.0
    keep_logs: bool = False
    gcs: tuple[str, ...] = ()  # `--gcs udp:HOST:PORT` for the ground station's bridge


@dataclass
class SwarmResult:
    ticks: int
    wall_s: float
    clock: ClockStats
    swarm: str
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    process_logs: Path | None = None
    lost: list[str] = field(default_factory=list)
    recorder_died: bool = False


def _router_session(port: int) -> Any:
    options = ZenohOptions(swarm="router", listen=(f"tcp/127.0.0.1:{port}",), mode="router")
    return open_session(options)


def _wait_token(session: Any, token_key: str, timeout_s: float, children: list[Child]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = list(session.liveliness().get(token_key, timeout=1.0))
        if any(r.ok is not None for r in replies):
            return True
        if any(not c.alive() for c in children):
            return False
        time.sleep(0.1)
    return False


def run_swarm(
    scenario: Scenario,
    log_path: Path,
    options: SwarmOptions,
    *,
    progress: ProgressFn | None = None,
    hook: TickHook | None = None,
) -> SwarmResult:
    """Fly ``scenario`` as separate processes; the recorder writes ``log_path``."""
    bad_ids = [i for i in scenario.vehicle_ids if not 1 <= i <= 255]
    if bad_ids:
        raise UserError(
            f"{scenario.source}: the swarm engine needs MAVLink system ids 1-255 (got {bad_ids[:5]})"
        )
    swarm = f"run-{secrets.token_hex(4)}"
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    port_base = free_udp_base(scenario.vehicle_ids)
    proc_dir = Path(tempfile.mkdtemp(prefix=f"uavlink-{swarm}-"))
    zenoh_args = ["--swarm", swarm, "--zenoh-mode", "client", "--zenoh-connect", endpoint]
    common = [
        "--scenario",
        options.scenario_ref,
        *(["--seed", str(options.seed)] if options.seed is not None else []),
    ]
    session = _router_session(port)
    children: list[Child] = []
    clock: LockstepClock | None = None
    started = time.monotonic()
    try:
        recorder = Child(
            "recorder",
            [
                "record",
                "--log",
                str(log_path),
                *common,
                "--engine",
                "swarm",
                "--quiet",
                *zenoh_args,
            ],
            proc_dir,
        )
        children.append(recorder)
        if not _wait_token(session, key(swarm, "alive/recorder/0"), 30.0, children):
            raise UserError(f"the recorder did not start:\n{recorder.tail()}")
        # Real time: nobody waits for anybody beyond a tick's wall budget (DESIGN §7).
        tick_wall_s = scenario.period_ms / 1000.0 / options.speed
        realtime = ["--realtime", "--tick-timeout", f"{tick_wall_s:g}"] if options.realtime else []
        setpoint_wait = ["--setpoint-wait", "0"] if options.realtime else []
        for sysid in scenario.vehicle_ids:
            children.append(Child(f"vehicle-{sysid}", [
                "vehicle", "--sysid", str(sysid), "--port-base", str(port_base), "--mode", "OFFBOARD", *common,
                "--lockstep", *setpoint_wait, "--quiet", *zenoh_args,
            ], proc_dir))  # fmt: skip
        for sysid in scenario.vehicle_ids:
            children.append(Child(f"agent-{sysid}", [
                "agent", "--sysid", str(sysid), "--port-base", str(port_base), *common, *realtime, "--quiet", *zenoh_args,
            ], proc_dir))  # fmt: skip
        children.append(
            Child(
                "ground",
                [
                    "ground",
                    "--scenario",
                    options.scenario_ref,
                    "--quiet",
                    *(arg for address in options.gcs for arg in ("--gcs", address)),
                    *zenoh_args,
                ],
                proc_dir,
            )
        )
        expected = (
            {("vehicle", i) for i in scenario.vehicle_ids}
            | {("agent", i) for i in scenario.vehicle_ids}
            | {("ground", 0)}
        )
        lost: list[str] = []
        handles = SwarmHandles(swarm, port_base, endpoint, {c.name: c for c in children}, session)

        def on_tick(k: int, t: float) -> None:
            if progress is not None:
                progress(k, scenario.ticks)
            if hook is not None:
                hook(k, handles)

        clock = LockstepClock(
            session, swarm, period_ms=scenario.period_ms, ticks=scenario.ticks, expected=expected,
            realtime=options.realtime, speed=options.speed, start_timeout_s=options.start_timeout_s,
            tick_timeout_s=options.tick_timeout_s,
            on_tick=on_tick,
            on_lost=lambda role, tick: lost.append(f"{role[0]} {role[1]} at tick {tick}"),
        )  # fmt: skip
        missing = clock.wait_for_participants()
        if missing:
            dead = [c for c in children if not c.alive()]
            detail = "".join(
                f"\n--- {c.name} (exit {c.proc.returncode}):\n{c.tail()}" for c in dead
            )
            names = ", ".join(f"{r} {i}" for r, i in sorted(missing))
            raise UserError(
                f"the swarm did not come up within {options.start_timeout_s:g} s: missing {names}{detail}"
            )
        stats = clock.run()
        time.sleep(0.3)  # let the last samples reach the recorder
        recorder_died = not recorder.alive()
        codes = stop_all([c for c in children if c is not recorder])
        codes.update(stop_all([recorder], grace_s=130.0))  # it writes out its backlog first
        return SwarmResult(
            ticks=stats.ticks_published - 1, wall_s=time.monotonic() - started, clock=stats, swarm=swarm,
            exit_codes=codes, process_logs=proc_dir, lost=lost, recorder_died=recorder_died,
        )  # fmt: skip
    finally:
        if clock is not None:
            clock.stop()
        # Whatever happened (Ctrl-C, a failure): the recorder last, so the log closes cleanly.
        stop_all([c for c in children if c.name != "recorder"])
        stop_all([c for c in children if c.name == "recorder"], grace_s=130.0)
        if clock is not None:
            clock.close()
        session.close()
        summary = {c.name: c.proc.returncode for c in children}
        (proc_dir / "exit-codes.json").write_text(json.dumps(summary))
