"""The formation agents of one process stepped together, as arrays over all their links.

:func:`plan_agents` evaluates the delay rule of every link of every hosted agent in one
call; :func:`step_agents` gathers every link's sample from the process's ring
(:class:`~uavlink.control.agent_tick.SampleStore`) in one indexing, and one compiled call
(:func:`uavlink.control.compiled.agents_tick`, built from the core functions the batch
engine's tick compiles) gives every agent's law, inversion, saturation flags and setpoint;
only the payloads are built per agent. The per-list arrays (the links' rows, weights and
periods, the offsets of the commands in force, the obstacles) are built once and kept
while the same cores are stepped together.

Their results are each core's own, byte for byte, whatever the number of cores stepped
together: the delay rule's draws are hashes per link and tick, τ is evaluated link by link,
and each agent's rows of the compiled call depend only on its own inputs.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from uavlink.bus.messages import FormationCommand
from uavlink.control.payloads import AgentStep, control_payload, link_payload
from uavlink.core.airframe import AirframeParams
from uavlink.core.delay import LinkDelays, SampleChoice, loss_base, memoryless_tau
from uavlink.core.law import LawGains
from uavlink.scenario import Scenario

__all__ = ["AgentCore", "all_held", "plan_agents", "step_agents", "warm_up"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class AgentCore(Protocol):
    """What these calls need of a :class:`uavlink.control.agent_tick.AgentCore`."""

    sysid: int
    scenario: Scenario
    dt: float
    keys: IntArray
    senders: list[int]
    rows: IntArray
    logged: list[int]
    consensus_w: FloatArray
    collision_w: FloatArray
    obstacle_c: FloatArray
    obstacle_r: FloatArray
    u0: FloatArray
    gains: LawGains
    airframe_constants: AirframeParams
    delays: LinkDelays
    store: Any
    alone: object  # its arrays when stepped alone (here)

    def changes_at(self, tick: int, tau: FloatArray, loss: FloatArray) -> None: ...
    def delay_inputs(self, tick: int) -> tuple[FloatArray, FloatArray, int]: ...
    def oldest_tick(self, tick: int) -> int: ...
    def hold_plan(self, tick: int, tau: FloatArray, choice: SampleChoice, oldest: int) -> None: ...
    def planned(self, tick: int) -> tuple[FloatArray, SampleChoice, int]: ...
    def active_command(self, t: float) -> FormationCommand | None: ...


def _groups(items: Sequence[Any], key: Any) -> list[list[int]]:
    """Indices of ``items`` grouped by ``key(item)``, in first-seen order."""
    found: dict[Hashable, list[int]] = {}
    for i, item in enumerate(items):
        found.setdefault(key(item), []).append(i)
    return list(found.values())


class _Group:
    """The arrays of a list of cores stepped together: their links concatenated (core
    ``i``'s are ``first[i]:first[i + 1]``), and what the latest tick's commands and
    obstacles gave them."""

    def __init__(self, cores: tuple[AgentCore, ...]) -> None:
        self.cores = cores
        counts = [len(core.senders) for core in cores]
        self.first = np.zeros(len(cores) + 1, dtype=np.int64)
        self.first[1:] = np.cumsum(counts)
        self.bounds = list(zip(self.first[:-1].tolist(), self.first[1:].tolist(), strict=True))
        self.counts = counts
        self.keys = np.concatenate([core.keys for core in cores])
        self.consensus = np.concatenate([core.consensus_w for core in cores])
        self.collision = np.concatenate([core.collision_w for core in cores])
        self.dt = np.repeat(np.array([core.dt for core in cores]), counts)
        self.rows = np.concatenate([core.rows for core in cores])
        store = cores[0].store
        self.store = store if all(core.store is store for core in cores) else None
        first = cores[0]
        delay, seed, dt = first.scenario.delay, first.scenario.seed, first.dt
        # τ of all the links at once: one profile without memory, one seed, one period
        self.together = all(
            core.delays.memoryless
            and core.scenario.delay == delay
            and core.scenario.seed == seed
            and core.dt == dt
            for core in cores
        )
        self.phase = np.concatenate([core.delays.phase for core in cores])
        self.loss = np.full(len(self.keys), delay.loss)
        self._commands: tuple[FormationCommand, ...] = ()
        self._command_arrays: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]
        self._obstacles: tuple[tuple[FloatArray, FloatArray], ...] = ()
        self._needed: tuple[int, list[IntArray]] = (-1, [])  # the newest plan's sample ticks
        self.u0 = np.array([core.u0 for core in cores], dtype=np.float64).reshape(-1, 3)
        from uavlink.control import compiled

        self.out = compiled.AgentOutputs.zeros(len(cores))  # (read out before the next call)
        self._obstacle_arrays: tuple[FloatArray, FloatArray, IntArray]

    # -- the delay rule -------------------------------------------------------------------

    def plan(self, tick: int) -> list[IntArray]:
        """Each core's delay rule at ``tick`` (see :func:`plan_agents`)."""
        cores = self.cores
        if self.together:
            first = cores[0]
            raw = memoryless_tau(first.scenario.delay, self.phase, tick * first.dt)
            tau = np.maximum(raw, first.dt)
            loss = self.loss.copy()
            oldest = []
            for core, (a, b) in zip(cores, self.bounds, strict=True):
                core.delays.took(tick, raw[a:b])
                core.changes_at(tick, tau[a:b], loss[a:b])
                oldest.append(core.oldest_tick(tick))
            return self._choose(tick, tau, loss, oldest, [list(range(len(cores)))])
        inputs = [core.delay_inputs(tick) for core in cores]
        tau = np.concatenate([tau for tau, _, _ in inputs])
        loss = np.concatenate([loss for _, loss, _ in inputs])
        groups = _groups(cores, lambda c: (c.scenario.seed, c.dt, c.scenario.delay.initial_history))
        return self._choose(tick, tau, loss, [oldest for _, _, oldest in inputs], groups)

    def _choose(
        self,
        tick: int,
        tau: FloatArray,
        loss: FloatArray,
        oldest: list[int],
        groups: list[list[int]],
    ) -> list[IntArray]:
        from uavlink.control import compiled

        cores = self.cores
        needed: list[IntArray] = [np.zeros(0, dtype=np.int64) for _ in cores]
        oldest_links = np.repeat(np.array(oldest, dtype=np.int64), self.counts)
        for group in groups:
            if len(group) == len(cores):  # (all the links, in order)
                links: slice | IntArray = slice(None)
            else:
                links = np.concatenate([np.arange(*self.bounds[i]) for i in group])
            first = cores[group[0]]
            keys = self.keys[links]
            sample_tick, lost = np.empty(len(keys), dtype=np.int64), np.empty_like(keys)
            # The rule of choose_samples, compiled: each link against its receiver's history.
            compiled.choose_links(
                tick, tau[links], first.dt, keys, loss_base(first.scenario.seed), loss[links],
                oldest_links[links], first.scenario.delay.initial_history, sample_tick, lost,
            )  # fmt: skip
            at = 0
            for i in group:
                n = self.counts[i]
                own = SampleChoice(sample_tick=sample_tick[at : at + n], lost=lost[at : at + n])
                a, b = self.bounds[i]
                cores[i].hold_plan(tick, tau[a:b], own, oldest[i])
                needed[i] = own.sample_tick
                at += n
        # Forget what can no longer be chosen.
        if self.store is not None:
            self.store.advance({core.sysid: o for core, o in zip(cores, oldest, strict=True)})
        else:
            for core, oldest_i in zip(cores, oldest, strict=True):
                core.store.advance({core.sysid: oldest_i})
        self._needed = (tick, needed)
        return needed

    def all_held(self, tick: int) -> bool:
        """Whether every sample the plan of ``tick`` names is held (False if unknown): the
        agents need not wait, one by one, for any."""
        if self.store is None or self._needed[0] != tick:
            return False
        ticks = np.concatenate(self._needed[1])
        at = np.flatnonzero(ticks >= 0)
        return bool(self.store.held(self.rows[at], ticks[at]).all())

    # -- the law --------------------------------------------------------------------------

    def _command_rows(
        self, commands: tuple[FormationCommand, ...]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Per core ``p_0``, ``v_0``, ``t_start`` and its own offset, per link the sender's
        offset, of ``commands`` (one per core), built once per tuple of commands."""
        if len(commands) != len(self._commands) or any(
            a is not b for a, b in zip(commands, self._commands, strict=True)
        ):
            cores = self.cores
            self._commands = commands
            self._command_arrays = (
                np.array([c.p0 for c in commands], dtype=np.float64).reshape(-1, 3),
                np.array([c.v0 for c in commands], dtype=np.float64).reshape(-1, 3),
                np.array([c.t_start for c in commands], dtype=np.float64),
                np.array(
                    [c.offsets[str(core.sysid)] for core, c in zip(cores, commands, strict=True)],
                    dtype=np.float64,
                ).reshape(-1, 3),
                np.array(
                    [
                        c.offsets[str(j)]
                        for core, c in zip(cores, commands, strict=True)
                        for j in core.senders
                    ],
                    dtype=np.float64,
                ).reshape(-1, 3),
            )
        return self._command_arrays

    def _obstacle_rows(self) -> tuple[FloatArray, FloatArray, IntArray]:
        """The cores' obstacles concatenated (core ``i``'s are ``first[i]:first[i + 1]``),
        built again only when the obstacles of a core change."""
        now = tuple((core.obstacle_c, core.obstacle_r) for core in self.cores)
        if len(now) != len(self._obstacles) or any(
            a[0] is not b[0] or a[1] is not b[1] for a, b in zip(now, self._obstacles, strict=True)
        ):
            self._obstacles = now
            first = np.zeros(len(now) + 1, dtype=np.int64)
            first[1:] = np.cumsum([len(r) for _, r in now])
            self._obstacle_arrays = (
                np.concatenate([c for c, _ in now]).reshape(-1, 3),
                np.concatenate([r for _, r in now]),
                first,
            )
        return self._obstacle_arrays

    def _samples(
        self, plans: list[tuple[FloatArray, SampleChoice, int]]
    ) -> tuple[FloatArray, IntArray]:
        """Every link's ``[p, v]`` sample as planned (zeros for none) and the tick used (−1:
        none): a needed sample that never arrived (a dead neighbour) falls back to that
        sender's newest older sample, or drops the link for this tick."""
        used = np.concatenate([choice.sample_tick for _, choice, _ in plans])
        if self.store is not None:
            pv, found = self.store.gather(self.rows, used)
        else:
            parts = [
                core.store.gather(core.rows, choice.sample_tick)
                for core, (_, choice, _) in zip(self.cores, plans, strict=True)
            ]
            pv = np.concatenate([p for p, _ in parts])
            found = np.concatenate([f for _, f in parts])
        for e in np.flatnonzero(~found & (used >= 0)).tolist():  # never came
            i = int(np.searchsorted(self.first, e, side="right")) - 1
            core = self.cores[i]
            link = e - self.bounds[i][0]
            used[e] = s = core.store.newest_at_or_before(
                core.senders[link], int(used[e]), plans[i][2]
            )
            if s >= 0:
                pv[e], _ = core.store.gather(core.rows[link : link + 1], used[e : e + 1])
        return pv, used

    def step(
        self, ticks: list[int], commands: tuple[FormationCommand, ...], own: FloatArray
    ) -> list[Any]:
        """The cores' :class:`~uavlink.control.agent_tick.AgentStep` at ``ticks`` (one per
        core, planned), with ``commands`` in force and own states ``own`` ``(K, 6)``."""
        from uavlink.control import compiled

        cores = self.cores
        plans = [core.planned(tick) for core, tick in zip(cores, ticks, strict=True)]
        pv, used = self._samples(plans)
        p0, v0, t0, offsets, link_offsets = self._command_rows(commands)
        times = [
            tick * core.scenario.period_ms / 1000.0 for tick, core in zip(ticks, cores, strict=True)
        ]
        references = compiled.AgentReferences(
            np.array(ticks, dtype=np.int64), np.array(times), p0, v0, t0, self.u0
        )
        links = compiled.AgentLinks(pv, link_offsets, self.consensus, self.collision, used, self.dt)
        obstacle_c, obstacle_r, obstacle_first = self._obstacle_rows()
        out = self.out
        compiled.agents_tick(
            own, offsets, references, self.first, links, cores[0].gains, obstacle_c,
            obstacle_r, obstacle_first, cores[0].airframe_constants, out,
        )  # fmt: skip
        law, inputs, achieved = out.law.tolist(), out.inputs.tolist(), out.achieved.tolist()
        flags, q, thrust = out.flags.tolist(), out.q.tolist(), out.thrust.tolist()
        used_l = used.tolist()
        results = []
        for i, core in enumerate(cores):
            tau, choice, _ = plans[i]
            a = self.bounds[i][0]
            tick, t, command = ticks[i], times[i], commands[i]
            period_ms = core.scenario.period_ms
            control = control_payload(
                core.sysid, tick, t, command.id, law[i], inputs[i], achieved[i], flags[i]
            )
            logged = core.logged
            taus, lost = tau.tolist(), choice.lost.tolist()
            link = link_payload(
                core.sysid, tick, t, period_ms, [core.senders[e] for e in logged],
                [used_l[a + e] for e in logged], [taus[e] for e in logged],
                [lost[e] for e in logged],
            )  # fmt: skip
            setpoint = (q[i][0], q[i][1], q[i][2], q[i][3])
            step = AgentStep(setpoint, thrust[i], control, link, command.id)
            results.append(step)
        return results


_cache: dict[tuple[int, ...], _Group] = {}  # the newest lists of cores stepped together
_CACHED = 64


def _group_of(cores: Sequence[AgentCore]) -> _Group:
    """The :class:`_Group` of ``cores``, built once per list of cores (the same cores, by
    identity, are stepped together tick after tick; the entry holds them, so their ids
    stay theirs while it is kept). A core stepped alone keeps its own (``uavlink verify``
    steps every vehicle's core alone, more of them than the cache holds)."""
    if len(cores) == 1:
        alone = cores[0].alone
        if not isinstance(alone, _Group):
            alone = cores[0].alone = _Group((cores[0],))
        return alone
    key = tuple(map(id, cores))
    group = _cache.get(key)
    if group is None:
        group = _cache[key] = _Group(tuple(cores))
        while len(_cache) > _CACHED:
            del _cache[next(iter(_cache))]
    return group


def plan_agents(cores: Sequence[AgentCore], tick: int) -> list[IntArray]:
    """The delay rule of every core at ``tick``, over all their links in one call: τ (at
    least one period, with a test's :meth:`~uavlink.control.agent_tick.AgentCore.set_link`
    changes), the loss draws and the oldest tick each may choose. Each core holds its plan;
    returns per core the sample tick of each of its links (−1: none), which
    :meth:`~uavlink.control.agent_tick.AgentCore.missing` reads."""
    return _group_of(cores).plan(tick)


def all_held(cores: Sequence[AgentCore], tick: int) -> bool:
    """Whether every sample that :func:`plan_agents` of ``cores`` at ``tick`` named is held
    (one check for them all; False if that plan is not known)."""
    return _group_of(cores).all_held(tick)


def _kernel_key(core: AgentCore) -> tuple[object, object]:
    """Cores whose agents one compiled call can step: the same gains and airframe."""
    return core.gains, core.airframe_constants


def step_agents(steps: Sequence[tuple[AgentCore, int, list[float], list[float]]]) -> list[Any]:
    """The :class:`~uavlink.control.agent_tick.AgentStep` of every ``(core, tick, p, v)``
    (planned at ``tick``), or None without a command in force: one compiled call for all
    the agents with one (per gains and airframe: one for the agents of a process)."""
    results: list[Any] = [None] * len(steps)
    ready = []
    for i, (core, tick, _, _) in enumerate(steps):
        core.planned(tick)  # (raises unless planned)
        command = core.active_command(tick * core.scenario.period_ms / 1000.0)
        if command is not None:
            ready.append((i, command))
    cores = [steps[i][0] for i, _ in ready]
    for group in _groups(cores, _kernel_key):
        members = [ready[g] for g in group]
        own = np.array([steps[i][2][:3] + steps[i][3][:3] for i, _ in members], dtype=np.float64)
        out = _group_of([steps[i][0] for i, _ in members]).step(
            [steps[i][1] for i, _ in members], tuple(c for _, c in members), own.reshape(-1, 6)
        )
        for (i, _), result in zip(members, out, strict=True):
            results[i] = result
    return results


def warm_up(core: AgentCore) -> None:
    """Compile, or load from the cache, :func:`~uavlink.control.compiled.agents_tick` for
    the argument types :func:`step_agents` passes ``core``'s agent."""
    from uavlink.control import compiled

    n = len(core.senders)
    zeros, none = np.zeros(n), np.full(n, -1, dtype=np.int64)
    links = compiled.AgentLinks(np.zeros((n, 6)), np.zeros((n, 3)), zeros, zeros, none, zeros)
    one = np.zeros(1, dtype=np.int64)
    row = np.zeros((1, 3))
    references = compiled.AgentReferences(one, np.zeros(1), row, row, np.zeros(1), row)
    own = np.array([[0.0, 0.0, 3000.0, 100.0, 0.0, 0.0]])
    compiled.agents_tick(
        own, row, references, np.array([0, n], dtype=np.int64), links, core.gains,
        np.zeros((0, 3)), np.zeros(0), np.zeros(2, dtype=np.int64), core.airframe_constants,
        compiled.AgentOutputs.zeros(1),
    )  # fmt: skip
    compiled.choose_links(  # the delay rule
        0, np.ones(n), 0.02, none, np.uint64(1), zeros, none, True, none.copy(), none.copy()
    )
