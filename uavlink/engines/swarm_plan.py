"""What a swarm run is, before any process starts: its options, its result, and how its
vehicles and agents are packed into processes (docs/swarm.md "Packing") and named."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.bus.lockstep import ClockStats, LockstepClock
from uavlink.bus.trust import RunAccess
from uavlink.core.delay import min_delay_s
from uavlink.engines.children import Child
from uavlink.engines.hosts import HostFile, HostPlan
from uavlink.errors import UserError
from uavlink.process.addresses import DEFAULT_HOST, ids_text, parse_ids
from uavlink.scenario import Scenario

__all__ = [
    "AUTO_ONE_PROCESS_MAX",
    "EXTERNAL_SETPOINT_WAIT_S",
    "WINDOW_MAX_S",
    "SwarmError",
    "SwarmHandles",
    "SwarmOptions",
    "SwarmResult",
    "TickHook",
    "child_name",
    "host_packs",
    "lockstep_window",
    "roles_of",
    "vehicles_per_process",
]


class SwarmError(UserError):
    """The swarm could not start (a child exited, or did not come up): exit status 1."""

    exit_status = 1


@dataclass
class SwarmHandles:
    """What a run's hook (tests: fault injection) gets at every tick, and once with tick -1
    when every child has been started (before the swarm is up)."""

    swarm: str
    port_base: int
    zenoh_endpoint: str
    children: dict[str, Child]
    session: Any
    access: RunAccess  # the run's credentials (docs/security.md): client configs for outsiders
    clock: LockstepClock | None = None  # set before the hook's tick -1
    # Where guests connect: the run's guest gateway (docs/security.md "Denials are
    # counted"); None where the run has none (a host without the services): the router.
    guest_endpoint: str | None = None


TickHook = Callable[[int, SwarmHandles], None]


@dataclass(frozen=True)
class SwarmOptions:
    scenario_ref: str  # what children load: a bundled name or a TOML path
    # The swarm name (`uavlink run --swarm`); None: the host file's, else the scenario's
    # (docs/swarm.md, "Swarm names").
    swarm: str | None = None
    realtime: bool = False
    speed: float | None = None  # real time: X times the wall clock (None: 1); lockstep: at most X
    seed: int | None = None
    start_timeout_s: float = 90.0
    tick_timeout_s: float = 10.0
    keep_logs: bool = False  # keep the children's output folder after a clean run too
    gcs: tuple[str, ...] = ()  # `--gcs udp:HOST:PORT` for the ground station's bridge
    gcs_listen: str | None = None  # `--gcs-listen udp:HOST:PORT`: where that bridge listens
    # Vehicle i also pushes every frame to 127.0.0.1:out_base + i (`uavlink vehicle
    # --out-base`): a pymavlink `udpin:` client hears it without sending first (tests).
    out_base: int | None = None
    window: int | None = None  # lockstep ticks granted at once; None: lockstep_window()
    vehicles_per_process: int | None = None  # K; None: vehicles_per_process()'s choice
    log_rate_hz: float | None = None  # --log-rate: the recorder's; None: every tick
    # The clock waits for LockstepClock.release, and agents take LinkChange queries
    # (uavlink.testing's swarm; docs/testing.md).
    hold: bool = False
    # Vehicles that no uavlink agent flies: outside software does, over MAVLink
    # (`uavlink run --external-agent`); each is a process of its own that publishes its state.
    external_agents: tuple[int, ...] = ()
    # The ground station on the launcher's stderr: its live monitor on a terminal, else one
    # line per event (`uavlink run --monitor`).
    monitor: bool = False
    foxglove: int | None = None  # the recorder serves the log live on this port (--foxglove)
    # MAVLink 2 signing of every vehicle, agent and the GCS bridge (--signing-key): handed to
    # them in their environment, never on a command line; the recorder never gets it.
    signing_key: bytes | None = field(default=None, repr=False)
    # The run's router (docs/security.md, docs/multihost.md): more endpoints to listen on,
    # other routers to join, and the user's own Zenoh config (TLS, auth of other hosts,
    # ACL), merged with the run's credentials and access control.
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    # One scenario over several hosts (`--hosts FILE --host NAME`; docs/multihost.md):
    # this host runs its plan's vehicles and agents, and the services only if it says so.
    hosts: HostFile | None = None
    host: str | None = None


@dataclass
class SwarmResult:
    ticks: int
    wall_s: float
    clock: ClockStats
    swarm: str
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    process_logs: Path | None = None  # the children's output, kept unless the run was clean
    lost: list[str] = field(default_factory=list)  # "agent 2 at tick 150 (exit -9)"
    recorder_died: bool = False
    failure: str | None = None  # why the run ended early: "recorder exited (-9) at tick 250"
    failure_tail: str = ""  # the last lines that child wrote
    failed: dict[str, int | None] = field(default_factory=dict)  # children that did not exit 0
    tails: dict[str, str] = field(default_factory=dict)  # their last output lines, by name
    # A host of a multi-host run without the services (docs/multihost.md): its name. Its
    # log and report are the services host's; ``clock`` holds the ticks it saw.
    host: str | None = None
    # What the guest gateway denied, "<role> <message> <key kind>" -> count, to its end.
    denied: dict[str, int] = field(default_factory=dict)

    @property
    def clean(self) -> bool:
        """Every tick flown, nobody lost, every child exited 0."""
        return not self.lost and self.failure is None and not self.failed


# Wall seconds an external agent's vehicle waits for the setpoint of each lockstep tick
# before it flies the last one and counts a miss (docs/testing.md, "Bring your own agent").
EXTERNAL_SETPOINT_WAIT_S = 5.0

# The automatic packing: this many vehicle processes (and as many agent processes) at most.
# The automatic packing (docs/swarm.md "Packing"): one process per role up to this many
# vehicles, else one per core; measured on two cores, docs/PERFORMANCE.md.
AUTO_ONE_PROCESS_MAX = 24

# A window is at most this long: half the lead with which the ground station publishes a
# formation command (2 s of simulation time, docs/ground.md), so that a command is always
# out a second before any agent can be at its start.
WINDOW_MAX_S = 1.0


def lockstep_window(scenario: Scenario) -> int:
    """Ticks the lockstep clock grants at once: W = ⌊τ_min / Δt⌋ (at least 1), the
    smallest delay the scenario's profile can produce in ticks, so that every neighbour
    sample an agent uses inside a window was published before the window began (Chandy–
    Misra–Bryant lookahead); at most :data:`WINDOW_MAX_S` of simulation time. Results do not
    depend on W (agents wait for samples by ``seq``); only how often processes wait does."""
    period_s = scenario.period_ms / 1000.0
    tau_min = max(min_delay_s(scenario.delay), period_s)
    return max(
        1, min(math.floor(tau_min / period_s + 1e-9), math.floor(WINDOW_MAX_S / period_s + 1e-9))
    )


def vehicles_per_process(scenario: Scenario, requested: int | None = None) -> int:
    """K, the vehicles one vehicle process hosts (and the agents one agent process runs):
    ``requested`` if given (at least 1, at most the swarm), else the automatic choice
    (docs/swarm.md "Packing")."""
    n = len(scenario.vehicle_ids)
    if requested is not None:
        if requested < 1:
            raise UserError(f"--vehicles-per-process must be at least 1, got {requested}")
        return min(requested, n)
    processes = 1 if n <= AUTO_ONE_PROCESS_MAX else max(2, os.cpu_count() or 2)
    return max(1, math.ceil(n / processes))


def roles_of(child: Child) -> list[tuple[str, int]]:
    """The participants a child hosts: ``[("vehicle", 2)]`` for ``vehicle-2``,
    ``[("agent", 1), …, ("agent", 4)]`` for ``agents-1-4``; none for the recorder and the
    ground station."""
    role, _, idents = child.name.partition("-")
    if role not in ("vehicle", "agent", "vehicles", "agents"):
        return []
    return [(role.rstrip("s"), i) for i in parse_ids(idents, child.name)]


def _packs(ids: list[int], per_process: int) -> list[list[int]]:
    """The vehicle ids in consecutive groups of ``per_process``, one group per process."""
    return [ids[i : i + per_process] for i in range(0, len(ids), per_process)]


def host_packs(
    scenario: Scenario,
    external: list[int],
    per_process: int,
    hosts: HostFile | None,
    plan: HostPlan | None,
) -> tuple[list[list[int]], list[tuple[list[int], str]]]:
    """This host's vehicle packs, and its agent packs each with the address its vehicles
    listen on: the whole swarm on loopback without a host file; with one, the plan's
    vehicles and agents, the agents grouped by the host of their vehicles."""
    if hosts is None or plan is None:
        ids = [i for i in scenario.vehicle_ids if i not in external]
        return _packs(ids, per_process), [(p, DEFAULT_HOST) for p in _packs(ids, per_process)]
    vehicles = [i for i in scenario.vehicle_ids if i in plan.vehicles and i not in external]
    agent_packs: list[tuple[list[int], str]] = []
    for other in hosts.hosts:  # in the file's order: the same packs on every run
        ids = [i for i in scenario.vehicle_ids if i in plan.agents and i in other.vehicles]
        agent_packs += [(p, other.address) for p in _packs(ids, per_process)]
    return _packs(vehicles, per_process), agent_packs


def child_name(role: str, ids: list[int]) -> str:
    """``vehicle-3`` for one vehicle, ``vehicles-1-4`` for a process hosting 1 … 4."""
    return f"{role}-{ids[0]}" if len(ids) == 1 else f"{role}s-{ids_text(ids)}"
