"""The tick loop of an agent process: one loop, on one thread, for all its agents.

Per clock tick: each agent takes its vehicle's state (a lost vehicle's agent reports the
tick done there); then the delay rule of every flying agent, in one call
(:func:`uavlink.control.agent_batch.plan_agents`); in lockstep, the wait for the
neighbour samples it names, by ``seq``, agent after agent; then the law, the inversion and
the saturation flags of them all in one compiled call
(:func:`uavlink.control.agent_batch.step_agents`); then each sends its setpoint, and
then each publishes its state; their ``control`` and ``link`` payloads go in one put of
the process's records (:mod:`uavlink.bus.records`), and then each reports the tick done. The states go out
before any wait for a neighbour's sample, too: a process never waits with a state of its
own unpublished, so no two processes wait on each other. What each agent computes
depends only on its own inputs, so the results do not depend on how many agents a
process hosts (docs/swarm.md, "Packing").
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from functools import partial
from typing import Any, Protocol

from uavlink.bus.messages import Clock
from uavlink.bus.records import Records
from uavlink.control.agent_batch import all_held, plan_agents, step_agents
from uavlink.control.agent_tick import AgentCore, IntArray
from uavlink.control.payloads import AgentStep
from vehicles.agent_inputs import PeerInputs

__all__ = ["Agent", "fly_ticks"]


class Agent(Protocol):
    """What the loop needs of an agent (:class:`vehicles.agent.Agent`)."""

    sysid: int
    config: Any
    participant: Any
    inputs: PeerInputs
    deadline_misses: int
    records: Records  # the process's: control and link of all its agents, one put a tick

    def own_state(
        self, tick: Clock, stop: threading.Event
    ) -> tuple[list[float], list[float]] | None: ...
    def publish_state(self) -> None: ...
    def wait_samples(
        self,
        needed: IntArray,
        stop: threading.Event,
        before_waiting: Callable[[], None] | None = None,
    ) -> None: ...
    def send_setpoint(self, tick: Clock, result: AgentStep | None) -> None: ...
    def finish_tick(self, tick: Clock, result: AgentStep | None) -> None: ...


def _next_tick(agents: Sequence[Agent]) -> Clock | None:
    """The next clock tick, taken by every agent (they share one clock subscription, so
    each member's queue holds the same ticks); None on timeout."""
    tick = agents[0].participant.next_tick(timeout_s=0.5)
    if tick is None:
        return None
    for agent in agents[1:]:
        same = agent.participant.next_tick(timeout_s=agent.config.tick_timeout_s)
        if same is None or same.tick != tick.tick:
            raise RuntimeError(
                f"agent {agent.sysid} took tick {same and same.tick}, agent"
                f" {agents[0].sysid} tick {tick.tick}: one clock subscription gives both the same"
            )
    return tick


def fly_ticks(agents: Sequence[Agent], stop: threading.Event) -> None:
    """Fly ``agents`` (set up, with their cores) tick by tick until their final tick or
    ``stop``."""
    for agent in agents:
        agent.participant.ready()
    realtime = agents[0].config.realtime
    while not stop.is_set():
        tick = _next_tick(agents)
        if tick is None:
            continue
        k = tick.tick
        flying = []
        for agent in agents:
            own = agent.own_state(tick, stop)
            if stop.is_set():
                return
            if own is None:  # its vehicle is lost: the tick is done
                continue
            if tick.final:  # the end state, as the batch engine logs it: nothing to command
                agent.publish_state()
                agent.participant.done(k, agent.deadline_misses)
                continue
            flying.append((agent, own))
        if tick.final:
            return
        if not flying:
            continue
        cores = [_core(agent) for agent, _ in flying]
        with ExitStack() as locks:  # (no wait while several are held)
            for agent, _ in flying:
                locks.enter_context(agent.inputs.lock)
            needed = plan_agents(cores, k)
        publish_states = partial(_publish_states, [agent for agent, _ in flying])
        if not realtime and not all_held(cores, k):  # lockstep: wait for them by timestamp
            for (agent, _), samples in zip(flying, needed, strict=True):
                with agent.inputs.lock:
                    agent.wait_samples(samples, stop, before_waiting=publish_states)
        with ExitStack() as locks:
            for agent, _ in flying:
                locks.enter_context(agent.inputs.lock)
            results = step_agents(
                [(core, k, p, v) for core, (_, (p, v)) in zip(cores, flying, strict=True)]
            )
        # Every setpoint first, then the states, payloads and done reports: the vehicles
        # wait for their setpoints, not for the puts.
        for (agent, _), result in zip(flying, results, strict=True):
            agent.send_setpoint(tick, result)
        publish_states()
        for (agent, _), result in zip(flying, results, strict=True):
            agent.finish_tick(tick, result)
        for records in {agent.records for agent, _ in flying}:  # (the process's one)
            records.flush()
        for agent, _ in flying:
            agent.participant.done(k, agent.deadline_misses)


def _publish_states(agents: list[Agent]) -> None:
    for agent in agents:
        agent.publish_state()


def _core(agent: Agent) -> AgentCore:
    core = agent.inputs.core
    assert core is not None
    return core
