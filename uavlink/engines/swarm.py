"""The swarm engine: every part of a run as its own process, over MAVLink/UDP and Zenoh.

``run_swarm`` hosts a Zenoh router on a free loopback port (so concurrent runs never
meet) that takes only the run's own credentials, one role per kind of child, each allowed
its own keys (:mod:`uavlink.bus.trust`, docs/security.md), allocates the vehicles' UDP ports, names the swarm (the scenario's name unless told), starts the recorder,
one vehicle and one agent per scenario vehicle and the ground station, then runs the
clock (lockstep by default, real time on request) in this process. On completion, on
Ctrl-C or when something fails it stops every child (no orphans) and closes the log.

A watcher thread polls the children (every :data:`WATCH_S`): a child that exits during
start-up, or a recorder or ground station that exits mid-run, ends the run at once with
its last output; a vehicle or agent that exits mid-run is a lost participant (the others
fly on, docs/swarm.md "Faults") and makes the run unclean. The children's output folder
is removed after a clean run and kept (``SwarmResult.process_logs``) after any other.
"""

from __future__ import annotations

import json
import logging
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavlink.bus.keys import key, scenario_swarm
from uavlink.bus.lockstep import ClockStats, LockstepClock
from uavlink.bus.trust import RunAccess
from uavlink.engines.children import SELF_STOP_WAIT_S, Child, stop_all
from uavlink.engines.gateway import Gateway
from uavlink.engines.hosts import HostPlan, check_run_terms, run_terms, serve_run_terms
from uavlink.engines.member import follow_services
from uavlink.engines.router import refuse_a_flying_name, router_session, wait_token
from uavlink.engines.run_log import RunLogPublisher
from uavlink.engines.swarm_plan import (
    EXTERNAL_SETPOINT_WAIT_S,
    WINDOW_MAX_S,
    SwarmError,
    SwarmHandles,
    SwarmOptions,
    SwarmResult,
    TickHook,
    child_name,
    host_packs,
    lockstep_window,
    roles_of,
    vehicles_per_process,
)
from uavlink.errors import UserError
from uavlink.log.writer import salvage_partial
from uavlink.process.addresses import DEFAULT_HOST, ids_text
from uavlink.process.ports import free_tcp_port, free_udp_base
from uavlink.process.signing import child_environment
from uavlink.scenario import Scenario

__all__ = [
    "WINDOW_MAX_S",
    "SwarmError",
    "SwarmHandles",
    "SwarmOptions",
    "SwarmResult",
    "lockstep_window",
    "run_swarm",
    "vehicles_per_process",
]

log = logging.getLogger("uavlink.engines.swarm")
ProgressFn = Callable[[int, int], None]
WATCH_S = 0.2  # how often the launcher looks for children that exited


def _port_base(scenario: Scenario, out_base: int | None) -> int:
    """A free base for the vehicles' ports, clear of the ports they push to (nobody binds
    those, so they look free: a vehicle must never push into another's socket)."""
    ids = scenario.vehicle_ids
    for _ in range(16):
        base = free_udp_base(ids)
        if out_base is None or abs(base - out_base) > max(ids):
            return base
    raise SwarmError(f"no UDP port base clear of the vehicles' pushes from {out_base}")


def _exited(child: Child) -> str:
    return f"{child.name} exited ({child.proc.returncode})"


class _Watcher:
    """Polls the children; ends start-up, or the run, when one must not have exited."""

    def __init__(
        self, children: list[Child], current_tick: Callable[[], int], final_tick: int
    ) -> None:
        self.children = children
        self.current_tick = current_tick
        self.final_tick = final_tick
        self.phase = "start"  # "start", "run" (from tick 0), "end" (after the final tick)
        self.failure: Child | None = None
        self.failure_tick = -1
        self.exited_at: dict[str, int] = {}  # vehicles and agents that exited mid-run
        self.on_failure: Callable[[], None] = lambda: None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, name="swarm-watch", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _poll(self) -> None:
        seen: set[str] = set()
        while not self._stop.wait(WATCH_S):
            if self.phase == "end":
                return
            for child in self.children:
                if child.name in seen or child.alive():
                    continue
                seen.add(child.name)
                tick = self.current_tick()
                if tick >= self.final_tick:  # the final tick is out: everybody may leave
                    return
                if self.phase == "run" and roles_of(child):
                    self.exited_at[child.name] = tick
                    log.warning("%s at tick %d; the others fly on", _exited(child), tick)
                    continue
                if self.failure is None:
                    self.failure, self.failure_tick = child, tick
                    self.on_failure()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class _Launch:
    """One run of the swarm engine, from its processes' arguments to its result: the state
    ``run_swarm`` shares between starting the children, flying the clock and stopping."""

    def __init__(self, scenario: Scenario, log_path: Path, options: SwarmOptions) -> None:
        bad_ids = [i for i in scenario.vehicle_ids if not 1 <= i <= 255]
        if bad_ids:
            raise UserError(
                f"{scenario.source}: the swarm engine needs MAVLink system ids 1-255 (got {bad_ids[:5]})"
            )
        self.scenario, self.log_path, self.options = scenario, log_path, options
        hosts = options.hosts
        self.plan: HostPlan | None = hosts.host(options.host or "") if hosts is not None else None
        # The swarm's name: the host file's, else --swarm's, else the scenario's. Runs never
        # meet by it: each hosts its own router (docs/swarm.md, "Swarm names").
        self.swarm = (
            hosts.swarm if hosts is not None else options.swarm or scenario_swarm(scenario.name)
        )
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.port_base = (
            hosts.port_base if hosts is not None else _port_base(scenario, options.out_base)
        )
        self.proc_dir = Path(tempfile.mkdtemp(prefix=f"uavlink-{self.swarm}-"))
        self.zenoh_args = ["--swarm", self.swarm, "--zenoh-mode", "client", "--zenoh-connect", self.endpoint]  # fmt: skip
        self.scenario_args = ["--scenario", options.scenario_ref]
        # The seed: the recorder's metadata, the agents' delays, the vehicles' initial headings.
        seed = ["--seed", str(options.seed)] if options.seed is not None else []
        self.seeded = [*self.scenario_args, *seed]
        per_process = vehicles_per_process(scenario, options.vehicles_per_process)
        self.external = sorted(set(options.external_agents))
        unknown = [i for i in self.external if i not in scenario.vehicle_ids]
        if unknown:
            raise UserError(
                f"--external-agent {unknown[0]}: not a vehicle of {scenario.name} (ids {list(scenario.vehicle_ids)})"
            )
        self.vehicle_packs, self.agent_packs = host_packs(
            scenario, self.external, per_process, hosts, self.plan
        )
        self.access = RunAccess(self.swarm, self.proc_dir, config_file=options.zenoh_config)
        # The signing key in the environment of those that sign; the variable empty for the
        # recorder (and for everyone without a key): no child signs with a stray key.
        signs = {"vehicle", "agent", "ground"}
        self.env = {
            name: {
                **creds.env(),
                **child_environment(options.signing_key if name in signs else None),
            }
            for name, creds in self.access.credentials.items()
        }
        self.session = router_session(self.port, self.access, options, self.plan)
        self.children: list[Child] = []
        self.gateway: Gateway | None = None  # where guests connect (services host only)
        self.clock: LockstepClock | None = None
        self.run_log: RunLogPublisher | None = None  # the launcher's warnings into the log
        self.watcher: _Watcher | None = None
        self.clean = False
        self.started = time.monotonic()
        # Ctrl-C as a flag, not as a KeyboardInterrupt raised wherever the main thread is: one
        # raised while it is inside Zenoh's native code can be swallowed there (a launcher
        # under load once flew a whole run after its SIGINT and exited 0). The flag stops the
        # clock; the run then ends as interrupted at the next check.
        self.interrupted = threading.Event()
        # Real time: nobody waits for anybody beyond a tick's wall budget
        # (docs/swarm.md, "Real time").
        tick_wall_s = scenario.period_ms / 1000.0 / (options.speed or 1.0)
        self.clock_args = ["--clock", "realtime" if options.realtime else "lockstep"]
        self.tick_timeout = ["--tick-timeout", f"{tick_wall_s:g}"] if options.realtime else []
        bind = [] if self.plan is None else ["--bind", self.plan.address]
        out_base = [] if options.out_base is None else ["--out-base", str(options.out_base)]
        self.vehicle_args = ["--port-base", str(self.port_base), *out_base, *bind, "--mode", "OFFBOARD", *self.seeded, *self.clock_args, "--quiet", *self.zenoh_args]  # fmt: skip

    def check_name_free(self) -> None:
        """A run whose router joins others refuses a swarm name already flying there."""
        options = self.options
        joined = bool(options.zenoh_connect or options.zenoh_listen or options.hosts is not None)
        if joined:  # (a router of its own: nobody else's samples can reach it)
            refuse_a_flying_name(self.session, self.swarm)

    def on_interrupt(self, signum: int, frame: Any) -> None:
        self.interrupted.set()
        if self.clock is not None:
            self.clock.stop()

    def stop_if_interrupted(self) -> None:
        if self.interrupted.is_set():
            raise KeyboardInterrupt

    def handles(self) -> SwarmHandles:
        children = {c.name: c for c in self.children}
        return SwarmHandles(
            self.swarm, self.port_base, self.endpoint, children, self.session, self.access,
            guest_endpoint=None if self.gateway is None else self.gateway.endpoint,
        )  # fmt: skip

    def start_parts(self) -> None:
        """This host's vehicles and agents (without a host file: the whole swarm)."""
        options, env, proc_dir = self.options, self.env, self.proc_dir
        for ids in self.vehicle_packs:
            self.children.append(Child(child_name("vehicle", ids), [
                "vehicle", "--sysid", ids_text(ids), *self.vehicle_args,
            ], proc_dir, env=env["vehicle"]))  # fmt: skip
        for i in self.external:  # its own process: its setpoint wait is the external agent's
            if self.plan is not None and i not in self.plan.vehicles:
                continue
            wait = "0" if options.realtime else f"{EXTERNAL_SETPOINT_WAIT_S:g}"
            self.children.append(Child(child_name("vehicle", [i]), [
                "vehicle", "--sysid", str(i), *self.vehicle_args, "--publish-state", "--setpoint-wait", wait,
            ], proc_dir, env=env["vehicle"]))  # fmt: skip
        for ids, vehicle_host in self.agent_packs:
            where = [] if vehicle_host == DEFAULT_HOST else ["--vehicle-host", vehicle_host]
            self.children.append(Child(child_name("agent", ids), [
                "agent", "--sysid", ids_text(ids), "--port-base", str(self.port_base), *where, *self.seeded, *self.clock_args, *self.tick_timeout, "--quiet", *self.zenoh_args,
                *(["--link-changes"] if options.hold else []),
            ], proc_dir, env=env["agent"]))  # fmt: skip

    def fly_as_member(
        self, terms: dict[str, Any], hook: TickHook | None, progress: ProgressFn | None
    ) -> SwarmResult:
        """A host without the services: check the run's terms, start this host's parts and
        follow the services host's clock to the end."""
        options, plan = self.options, self.plan
        assert plan is not None
        agreed = check_run_terms(
            self.session, self.swarm, terms, options.start_timeout_s, self.interrupted
        )
        self.stop_if_interrupted()
        if not agreed:
            return SwarmResult(
                ticks=-1, wall_s=time.monotonic() - self.started, clock=ClockStats(), swarm=self.swarm,
                exit_codes={}, process_logs=None, host=plan.name,
                failure=f"no services host within {options.start_timeout_s:g} s",
            )  # fmt: skip
        self.start_parts()
        if hook is not None:  # (once, tick -1: every process of this host is started)
            hook(-1, self.handles())
        outcome = follow_services(
            self.session, self.swarm, self.scenario, self.children, self.interrupted,
            options.start_timeout_s, progress,
        )  # fmt: skip
        self.stop_if_interrupted()
        member = SwarmResult(
            ticks=outcome.ticks, wall_s=time.monotonic() - self.started,
            clock=ClockStats(ticks_published=outcome.ticks + 1, bad_clock_messages=outcome.bad_clock_messages),
            swarm=self.swarm, exit_codes=outcome.exit_codes, process_logs=self.proc_dir, lost=outcome.lost,
            failure=outcome.failure, failed=outcome.failed, tails=outcome.tails, host=plan.name,
        )  # fmt: skip
        self.clean = member.clean
        if self.clean:
            member.process_logs = None
        return member

    def start_services(self) -> Child:
        """The recorder (up before anybody publishes), this host's parts, the ground station."""
        options, scenario_args = self.options, self.scenario_args
        # The guest gateway starts beside the recorder; it is waited for once the parts are
        # started (nobody waits for it: guests only watch).
        routers = {str(z) for z in self.session.info.routers_zid()}
        self.gateway = Gateway(self.access, self.endpoint, self.proc_dir, self.env["gateway"])
        recorder = Child(
            "recorder",
            [
                # (the launcher checked --log; the duration flown, for the metadata)
                "record", "--log", str(self.log_path), "--force", *self.seeded, "--engine", "swarm",
                "--duration", repr(self.scenario.duration_s),
                *(["--log-rate", repr(options.log_rate_hz)] if options.log_rate_hz else []),
                "--quiet", *self.zenoh_args, "--denials", str(self.gateway.counts_path),
                *([] if options.foxglove is None else ["--foxglove", str(options.foxglove)]),
            ],
            self.proc_dir,
            env=self.env["recorder"],
        )  # fmt: skip
        self.children.append(recorder)
        if not wait_token(self.session, key(self.swarm, "alive/recorder/0"), 30.0, self.children):
            state = _exited(recorder) if not recorder.alive() else "recorder did not start"
            raise SwarmError(
                f"the swarm did not start: {state}:\n{recorder.tail()}\nprocess logs: {self.proc_dir}"
            )
        self.start_parts()
        ground = [
            "ground", *scenario_args, *([] if options.monitor else ["--quiet"]),
            *(arg for address in options.gcs for arg in ("--gcs", address)),
            *(["--gcs-listen", options.gcs_listen] if options.gcs_listen else []),
            *self.zenoh_args,
        ]  # fmt: skip
        self.children.append(
            Child("ground", ground, self.proc_dir, env=self.env["ground"], terminal=options.monitor)
        )
        self.gateway.wait_up(self.session, routers)  # (the run flies without one)
        return recorder

    def new_clock(
        self, handles: SwarmHandles, lost_at: dict[tuple[str, int], int],
        hook: TickHook | None, progress: ProgressFn | None,
    ) -> LockstepClock:  # fmt: skip
        """The run's clock, expecting every vehicle, every uavlink agent and the station."""
        scenario, options = self.scenario, self.options
        expected = (
            {("vehicle", i) for i in scenario.vehicle_ids}
            | {("agent", i) for i in scenario.vehicle_ids if i not in self.external}
            | {("ground", 0)}
        )

        def on_lost(role: tuple[str, int], tick: int) -> None:
            lost_at.setdefault(role, tick)

        def on_tick(k: int, t: float) -> None:
            if progress is not None:
                progress(k, scenario.ticks)
            if hook is not None:
                hook(k, handles)

        return LockstepClock(
            self.session, self.swarm, period_ms=scenario.period_ms, ticks=scenario.ticks, expected=expected,
            realtime=options.realtime, speed=options.speed, start_timeout_s=options.start_timeout_s,
            tick_timeout_s=options.tick_timeout_s,
            window=options.window if options.window is not None else lockstep_window(scenario),
            on_tick=on_tick,
            on_lost=on_lost,
            hold=options.hold,
        )  # fmt: skip

    def check_started(self, watcher: _Watcher, missing: set[tuple[str, int]]) -> None:
        """A SwarmError with every dead child's last output if the swarm did not come up."""
        if watcher.failure is None and not missing:
            return
        dead = [c for c in self.children if not c.alive()]
        detail = "".join(f"\n--- {_exited(c)}:\n{c.tail()}" for c in dead)
        if watcher.failure is not None:
            what = f"{_exited(watcher.failure)} during start-up"
        else:
            names = ", ".join(f"{r} {i}" for r, i in sorted(missing))
            what = f"not up within {self.options.start_timeout_s:g} s: missing {names}"
        raise SwarmError(f"the swarm did not start: {what}{detail}\nprocess logs: {self.proc_dir}")

    def fly_with_services(self, hook: TickHook | None, progress: ProgressFn | None) -> SwarmResult:
        """The services host (or the only one): start everything, run the clock, stop."""
        recorder = self.start_services()
        lost_at: dict[tuple[str, int], int] = {}
        handles = self.handles()
        clock = self.clock = self.new_clock(handles, lost_at, hook, progress)
        handles.clock = clock
        if self.gateway is not None:
            clock.denied = self.gateway.counts
        period_s = self.scenario.period_ms / 1000.0
        self.run_log = RunLogPublisher(
            self.session, self.swarm, lambda: max(clock.current_tick, 0) * period_s
        )
        self.stop_if_interrupted()
        watcher = self.watcher = _Watcher(
            self.children, lambda: clock.current_tick, self.scenario.ticks
        )
        watcher.on_failure = clock.stop
        watcher.start()
        if hook is not None:
            hook(-1, handles)
        missing = clock.wait_for_participants()
        self.stop_if_interrupted()
        self.check_started(watcher, missing)
        watcher.phase = "run"
        stats = clock.run()
        self.stop_if_interrupted()
        watcher.phase = "end"
        watcher.stop()
        result = self.wind_down(recorder, stats, handles, lost_at)
        self.stop_if_interrupted()
        self.clean = result.clean
        if self.clean and not self.options.keep_logs:
            result.process_logs = None
        return result

    def wind_down(
        self, recorder: Child, stats: ClockStats, handles: SwarmHandles,
        lost_at: dict[tuple[str, int], int],
    ) -> SwarmResult:  # fmt: skip
        """After the final tick (or a failure): stop every child, the recorder last, and say
        who was lost, who failed and why the run ended early."""
        assert self.watcher is not None
        children, ended_early = self.children, self.watcher.failure
        if ended_early is None:
            time.sleep(0.3)  # let the last samples reach the recorder
            # Agents and the station end by themselves after the final tick (closing their
            # session waits for the recorder to confirm their last samples): let them,
            # bounded, before the stop signal (vehicles run until stopped).
            deadline = time.monotonic() + SELF_STOP_WAIT_S
            for child in children:
                if child.name.startswith(("agent-", "agents-", "ground")):  # (packed: agents-a-b)
                    child.wait(max(0.0, deadline - time.monotonic()))
        codes = stop_all([c for c in children if c is not recorder], grace_s=15.0)
        denied = self.gateway.stop() if self.gateway is not None else {}
        stats.denied = denied  # the final counts (the recorder writes them to the log too)
        codes.update(stop_all([recorder], grace_s=130.0))  # it writes out its backlog first
        recorder_died = ended_early is recorder or codes.get("recorder") != 0
        exit_of: dict[tuple[str, int], int | None] = {}
        for child in children:
            for role in roles_of(child):
                exit_of[role] = codes.get(child.name)
        for name, tick in self.watcher.exited_at.items():
            for role in roles_of(handles.children[name]):
                lost_at.setdefault(role, tick)
        lost = [
            f"{role} {ident} at tick {tick}"
            + (f" (exit {exit_of[(role, ident)]})" if exit_of.get((role, ident)) else "")
            for (role, ident), tick in sorted(lost_at.items(), key=lambda item: item[1])
        ]
        failure = failure_tail = None
        if ended_early is not None:
            failure = f"{_exited(ended_early)} at tick {self.watcher.failure_tick}"
            failure_tail = ended_early.tail()
        elif stats.stalled:  # (lockstep waits for the living: docs/swarm.md "Faults")
            failure = f"the swarm stalled at {stats.stalled}"
        return SwarmResult(
            ticks=stats.ticks_published - 1, wall_s=time.monotonic() - self.started, clock=stats, swarm=self.swarm,
            exit_codes=codes, process_logs=self.proc_dir, lost=lost, recorder_died=recorder_died,
            failure=failure, failure_tail=failure_tail or "", denied=denied,
            failed={c.name: codes.get(c.name) for c in children if not c.stopped_as_asked()},
            tails={c.name: c.tail() for c in children if not c.stopped_as_asked()},
        )  # fmt: skip

    def close(self) -> None:
        """Whatever happened (Ctrl-C, a failure): every child stopped, the recorder last so
        the log closes cleanly; the children's output removed after a clean run, else kept."""
        if self.watcher is not None:
            self.watcher.phase = "end"
            self.watcher.stop()
        if self.clock is not None:
            self.clock.stop()
        if self.run_log is not None:
            self.run_log.close()
        stop_all([c for c in self.children if c.name != "recorder"])
        if self.gateway is not None:
            self.gateway.stop()
        stop_all([c for c in self.children if c.name == "recorder"], grace_s=130.0)
        if any(c.name == "recorder" for c in self.children):
            salvage_partial(self.log_path)  # a recorder that died: what it wrote, in place
        if self.clock is not None:
            self.clock.close()
        self.session.close()
        if (self.clean or not self.children) and not self.options.keep_logs:
            shutil.rmtree(self.proc_dir, ignore_errors=True)  # (none: nothing to keep)
        else:
            summary = {c.name: c.proc.returncode for c in self.children}
            (self.proc_dir / "exit-codes.json").write_text(json.dumps(summary))
            if sys.exc_info()[0] is KeyboardInterrupt:
                print(f"process logs: {self.proc_dir}", file=sys.stderr)


def run_swarm(
    scenario: Scenario,
    log_path: Path,
    options: SwarmOptions,
    *,
    progress: ProgressFn | None = None,
    hook: TickHook | None = None,
) -> SwarmResult:
    """Fly ``scenario`` as separate processes; the recorder writes ``log_path``.

    Raises :class:`SwarmError` when the swarm does not come up (a child exited during
    start-up: its last output is in the message). Returns a :class:`SwarmResult` otherwise,
    also when the run ended early because the recorder or the ground station exited
    (``failure``) or lost participants (``lost``).
    """
    launch = _Launch(scenario, log_path, options)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous_handler = signal.signal(signal.SIGINT, launch.on_interrupt) if in_main_thread else None
    # Every host must fly the same run (scenario, law, seed, clock, key): the services
    # host says its terms, each other host compares its own before it starts.
    terms = run_terms(
        scenario, realtime=options.realtime, signing_key=options.signing_key,
        external=launch.external,
    )  # fmt: skip
    try:
        if launch.plan is not None and not launch.plan.services:
            return launch.fly_as_member(terms, hook, progress)
        launch.check_name_free()
        if launch.plan is not None:  # (undeclared with the session)
            serve_run_terms(launch.session, launch.swarm, terms)
        return launch.fly_with_services(hook, progress)
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)
        launch.close()
