"""The formation agents of one process stepped together: one delay-rule call over every
link of every hosted agent, and one compiled call for their laws, inversions and
saturation flags (:func:`uavlink.control.compiled.agents_tick`, built from the core
functions the batch engine's tick compiles).

:func:`plan_agents` and :func:`step_agents` take the :class:`AgentCore` of each agent;
their results are each core's own, byte for byte, whatever the number of cores stepped
together: the delay rule's draws are hashes per link and tick, and each agent's rows of
the compiled call depend only on its own inputs.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from uavlink.core.airframe import AirframeParams
from uavlink.core.delay import SampleChoice, choose_samples
from uavlink.core.law import LawGains, NeighbourSamples
from uavlink.scenario import Scenario

__all__ = ["AgentCore", "plan_agents", "step_agents", "warm_up"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class AgentCore(Protocol):
    """What these calls need of a :class:`uavlink.control.agent_tick.AgentCore`."""

    sysid: int
    scenario: Scenario
    dt: float
    keys: IntArray
    senders: list[int]
    consensus_w: FloatArray
    collision_w: FloatArray
    obstacle_c: FloatArray
    obstacle_r: FloatArray
    gains: LawGains
    airframe_constants: AirframeParams

    def delay_inputs(self, tick: int) -> tuple[FloatArray, FloatArray, int]: ...
    def take_choice(
        self, tick: int, tau: FloatArray, choice: SampleChoice, oldest: int
    ) -> IntArray: ...
    def link_offsets(self, command: Any) -> FloatArray: ...
    def prepare(self, tick: int, p: list[float], v: list[float]) -> Any: ...
    def result(
        self, prep: Any, law: FloatArray, inputs: FloatArray, achieved: FloatArray, flags: int
    ) -> Any: ...


def _groups(items: Sequence[Any], key: Any) -> list[list[int]]:
    """Indices of ``items`` grouped by ``key(item)``, in first-seen order."""
    found: dict[Hashable, list[int]] = {}
    for i, item in enumerate(items):
        found.setdefault(key(item), []).append(i)
    return list(found.values())


def plan_agents(cores: Sequence[AgentCore], tick: int) -> list[IntArray]:
    """:meth:`AgentCore.plan` of every core at ``tick``: the delay rule over all their links
    in one call (per seed and period: one for the agents of a process); per core the
    sample tick of each of its links (−1: none), which :meth:`AgentCore.missing` reads."""
    from uavlink.control.compiled import skip_lost

    inputs = [core.delay_inputs(tick) for core in cores]
    needed: list[IntArray] = [np.zeros(0, dtype=np.int64) for _ in cores]
    for group in _groups(
        cores, lambda c: (c.scenario.seed, c.dt, c.scenario.delay.initial_history)
    ):
        tau = np.concatenate([inputs[i][0] for i in group])
        loss = np.concatenate([inputs[i][1] for i in group])
        keys = np.concatenate([cores[i].keys for i in group])
        oldest = np.concatenate([np.full(len(inputs[i][0]), inputs[i][2]) for i in group])
        first = cores[group[0]]
        # choose_samples compares the sample ticks with oldest_tick elementwise: an array
        # gives each link its receiver's history.
        choice = choose_samples(
            tick, tau, first.dt, keys, first.scenario.seed, loss, oldest,
            first.scenario.delay.initial_history, skip_lost,
        )  # fmt: skip
        at = 0
        for i in group:
            n = len(inputs[i][0])
            own = SampleChoice(
                sample_tick=choice.sample_tick[at : at + n], lost=choice.lost[at : at + n]
            )
            needed[i] = cores[i].take_choice(tick, inputs[i][0], own, inputs[i][2])
            at += n
    return needed


def _kernel_key(core: AgentCore) -> tuple[object, object]:
    """Cores whose agents one compiled call can step: the same gains and airframe."""
    return core.gains, core.airframe_constants


def step_agents(
    steps: Sequence[tuple[AgentCore, int, list[float], list[float]]],
) -> list[Any]:
    """:meth:`AgentCore.step` of every ``(core, tick, p, v)``: one compiled call for all the
    agents with a command (per gains and airframe: one for the agents of a process)."""
    results: list[Any] = [None] * len(steps)  # an AgentStep, or None without a command
    prepared = [(i, core.prepare(tick, p, v)) for i, (core, tick, p, v) in enumerate(steps)]
    ready = [(i, prep) for i, prep in prepared if prep is not None]
    cores = [steps[i][0] for i, _ in ready]
    for group in _groups(cores, _kernel_key):
        members = [ready[g] for g in group]
        out = _compiled_call([steps[i][0] for i, _ in members], [prep for _, prep in members])
        for row, (i, prep) in enumerate(members):
            results[i] = steps[i][0].result(
                prep, out.law[row], out.inputs[row], out.achieved[row], int(out.flags[row])
            )
    return results


class _Links(NamedTuple):
    """What the links of a list of cores give the compiled call every tick: the links per
    core (``counts``), where each core's begin (``first``), their weights and periods."""

    cores: tuple[AgentCore, ...]
    counts: list[int]
    first: IntArray
    consensus: FloatArray
    collision: FloatArray
    dt: FloatArray


_links_cache: list[_Links] = []  # the newest few lists of cores stepped together


def _links_of(cores: list[AgentCore]) -> _Links:
    """:class:`_Links` of ``cores``, built once per list of cores (the same cores, by
    identity, are stepped together tick after tick)."""
    for entry in _links_cache:
        if len(entry.cores) == len(cores) and all(
            a is b for a, b in zip(entry.cores, cores, strict=True)
        ):
            return entry
    counts = [len(core.senders) for core in cores]
    first = np.zeros(len(cores) + 1, dtype=np.int64)
    first[1:] = np.cumsum(counts)
    entry = _Links(
        cores=tuple(cores), counts=counts, first=first,
        consensus=np.concatenate([core.consensus_w for core in cores]),
        collision=np.concatenate([core.collision_w for core in cores]),
        dt=np.repeat(np.array([core.dt for core in cores]), counts),
    )  # fmt: skip
    _links_cache.insert(0, entry)
    del _links_cache[8:]
    return entry


def _compiled_call(cores: list[AgentCore], preps: list[Any]) -> Any:
    """One :func:`~uavlink.control.compiled.agents_tick` over ``cores`` (one gains, one
    airframe), their inputs ``preps``; returns its :class:`AgentOutputs`."""
    from uavlink.control import compiled

    k = len(cores)
    links = _links_of(cores)
    used = np.concatenate([prep.used for prep in preps])
    sampled = (used >= 0).astype(np.float64)
    tick = np.repeat(np.array([prep.tick for prep in preps], dtype=np.int64), links.counts)
    samples = NeighbourSamples(
        pv=np.concatenate([prep.rows for prep in preps]).reshape(-1, 6),
        offsets=np.concatenate(
            [core.link_offsets(prep.command) for core, prep in zip(cores, preps, strict=True)]
        ).reshape(-1, 3),
        consensus=links.consensus * sampled,
        collision=links.collision * sampled,
        age_s=((tick - used) * links.dt).astype(np.float64),
    )
    own = np.array([prep.p[:3] + prep.v[:3] for prep in preps], dtype=np.float64).reshape(k, 6)
    state = np.array([prep.state for prep in preps], dtype=np.float64).reshape(k, 6)
    offsets = np.array(
        [prep.command.offsets[str(core.sysid)] for core, prep in zip(cores, preps, strict=True)],
        dtype=np.float64,
    ).reshape(k, 3)
    reference = np.array([prep.reference for prep in preps], dtype=np.float64).reshape(k, 3, 3)
    obstacle_first = np.zeros(k + 1, dtype=np.int64)
    obstacle_first[1:] = np.cumsum([len(core.obstacle_r) for core in cores])
    obstacle_c = np.concatenate([core.obstacle_c for core in cores]).reshape(-1, 3)
    obstacle_r = np.concatenate([core.obstacle_r for core in cores])
    out = compiled.AgentOutputs(
        np.zeros((k, 4, 3)), np.zeros((k, 3)), np.zeros((k, 3)), np.zeros(k, dtype=np.int64)
    )
    compiled.agents_tick(
        own, state, offsets, reference, links.first, samples, cores[0].gains, obstacle_c,
        obstacle_r, obstacle_first, cores[0].airframe_constants, out,
    )  # fmt: skip
    return out


def warm_up(core: AgentCore) -> None:
    """Compile, or load from the cache, :func:`~uavlink.control.compiled.agents_tick` for
    the argument types :func:`step_agents` passes ``core``'s agent."""
    from uavlink.control import compiled

    n = len(core.senders)
    zeros = np.zeros(n)
    samples = NeighbourSamples(np.zeros((n, 6)), np.zeros((n, 3)), zeros, zeros, zeros)
    own = np.array([[0.0, 0.0, 3000.0, 100.0, 0.0, 0.0]])
    state = np.array([[0.0, 0.0, 3000.0, 100.0, 0.0, 0.0]])
    out = compiled.AgentOutputs(
        np.zeros((1, 4, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, dtype=np.int64)
    )
    compiled.agents_tick(
        own, state, np.zeros((1, 3)), np.zeros((1, 3, 3)), np.array([0, n], dtype=np.int64),
        samples, core.gains, np.zeros((0, 3)), np.zeros(0), np.zeros(2, dtype=np.int64),
        core.airframe_constants, out,
    )  # fmt: skip
    one = np.zeros(1, dtype=np.int64)  # the delay rule's walk past lost samples
    compiled.skip_lost(one, one + 1, np.uint64(1), np.ones(1), one.copy(), one.copy())
