"""The formation agent's per-tick computation, without I/O (one vehicle's share of Eq. 11).

A formation agent (``uavlink agent``) feeds this core with its own vehicle's state (from
MAVLink telemetry), its neighbours' state samples (from Zenoh) and the ground station's
formation commands and obstacles; the core applies the delay rule of
:mod:`uavlink.core.delay` (same seeded draws as the batch engine), the control law of
:mod:`uavlink.core.law` and the inversion of :mod:`uavlink.core.inversion` (the functions
the batch engine compiles; the agents of a process call them compiled, all at once:
:mod:`uavlink.control.agent_batch`), and returns the setpoint and what to log
(:mod:`uavlink.control.payloads`).
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numpy.typing import NDArray

from uavlink.bus.messages import FormationCommand, Obstacles
from uavlink.control.agent_batch import plan_agents, step_agents, warm_up
from uavlink.control.checks import (
    MAX_COMMANDS,
    MAX_LINK_DELAY_S,
    check_command,
    check_obstacles,
)
from uavlink.control.payloads import AgentStep
from uavlink.core.airframe import Airframe, AirframeParams
from uavlink.core.delay import (
    DelayProfile,
    LinkDelays,
    SampleChoice,
    history_ticks,
    link_keys,
)
from uavlink.core.laws import law_gains
from uavlink.core.reference import active_command
from uavlink.core.topology import law_links
from uavlink.scenario import Scenario

__all__ = ["AgentCore", "SampleStore"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


Sample = tuple[list[float], list[float]]


class SampleStore:
    """Neighbours' state samples by sender and tick: one agent's, or one for all the agents
    of a process (they take every sample once). The first sample of a (sender, tick) stays.

    The samples are held in arrays the agents' compiled call reads directly: a ring of
    ticks per sender (:attr:`pv`, ``[p, v]`` by row and slot ``tick % size``, and
    :attr:`stamp`, the tick a slot holds, −1 for none; a sender's row from :meth:`rows`).
    The ring grows (twice the ticks) before a sample could overwrite one still held.

    Each agent that reads it is a *member* and says, as it plans each tick, the oldest tick
    its delay rule may still choose (:meth:`advance`); a sample older than every member's
    is forgotten, and one that old is refused. Before any member exists the store holds at
    most ``max_pending`` samples."""

    def __init__(self, max_pending: int = 4096, ticks: int = 128) -> None:
        self._row: dict[int, int] = {}
        self.size = ticks
        self.pv = np.zeros((8, ticks, 6))
        self.stamp = np.full((8, ticks), -1, dtype=np.int64)
        self.lock = threading.Lock()  # adding, growing, and a reader's gather
        self._oldest: dict[int, int] = {}  # member → its oldest tick
        self._floor = 0  # min over the members: nothing older is kept
        self.max_pending = max_pending
        self._pending = 0

    def _row_of(self, sender: int) -> int:
        row = self._row.get(sender)
        if row is None:
            row = self._row[sender] = len(self._row)
            if row >= self.stamp.shape[0]:  # more senders: twice the rows
                grown = 2 * self.stamp.shape[0]
                self.pv = np.concatenate([self.pv, np.zeros_like(self.pv)])[:grown]
                self.stamp = np.concatenate([self.stamp, np.full_like(self.stamp, -1)])[:grown]
        return row

    def rows(self, senders: list[int]) -> IntArray:
        """The ring rows of ``senders`` (given a row on first sight)."""
        with self.lock:
            return np.array([self._row_of(j) for j in senders], dtype=np.int64)

    def _grow(self) -> None:
        """Twice the ticks per sender, every sample held moved to its slot."""
        size = 2 * self.size
        pv, stamp = (
            np.zeros((self.pv.shape[0], size, 6)),
            np.full((self.pv.shape[0], size), -1, dtype=np.int64),
        )
        row, slot = np.nonzero(self.stamp >= self._floor)
        ticks = self.stamp[row, slot]
        pv[row, ticks % size] = self.pv[row, slot]
        stamp[row, ticks % size] = ticks
        self.pv, self.stamp, self.size = pv, stamp, size

    def add(self, sender: int, tick: int, p: list[float], v: list[float]) -> bool:
        """Store a sample; False if one of that (sender, tick) is held, it is older than
        every member's window, or the store is full before any member exists."""
        with self.lock:
            if tick < self._floor:
                return False
            row = self._row_of(sender)
            held = int(self.stamp[row, tick % self.size])
            if held == tick:
                return False
            if not self._oldest:
                if self._pending >= self.max_pending:
                    return False
                self._pending += 1
            while held >= self._floor:  # a sample still held in its slot: more ticks
                self._grow()
                held = int(self.stamp[row, tick % self.size])
            slot = tick % self.size
            self.pv[row, slot] = (p[0], p[1], p[2], v[0], v[1], v[2])
            self.stamp[row, slot] = tick
            return True

    def full(self) -> bool:
        """No member yet, and ``max_pending`` samples held."""
        return not self._oldest and self._pending >= self.max_pending

    def samples_of(self, sender: int) -> dict[int, Sample]:
        """``sender``'s samples held, by tick (a copy)."""
        with self.lock:
            row = self._row.get(sender)
            if row is None:
                return {}
            slots = np.flatnonzero(self.stamp[row] >= self._floor)
            return {
                int(self.stamp[row, k]): (
                    self.pv[row, k, :3].tolist(),
                    self.pv[row, k, 3:].tolist(),
                )
                for k in slots
            }

    def held(self, rows: IntArray, ticks: IntArray) -> NDArray[np.bool_]:
        """Whether the sample of ``ticks[e]`` (≥ 0) of the sender of row ``rows[e]`` is held."""
        with self.lock:
            return self.stamp[rows, ticks % self.size] == ticks

    def gather(self, rows: IntArray, ticks: IntArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The ``[p, v]`` rows of those samples (zeros where not held), and which are held."""
        with self.lock:
            slots = ticks % self.size
            found = (self.stamp[rows, slots] == ticks) & (ticks >= 0)
            pv = self.pv[rows, slots]
        pv[~found] = 0.0
        return pv, found

    def newest_at_or_before(self, sender: int, tick: int, oldest: int) -> int:
        """The newest tick of ``sender``'s samples in ``[oldest, tick]``, or −1."""
        with self.lock:
            row = self._row.get(sender)
            if row is None:
                return -1
            stamps = self.stamp[row]
            inside = stamps[(stamps >= max(oldest, self._floor)) & (stamps <= tick)]
            return int(inside.max()) if inside.size else -1

    def advance(self, members: dict[int, int]) -> None:
        """Each of ``members`` (an agent's id → a tick) no longer chooses ticks before its
        tick."""
        with self.lock:
            self._oldest.update(members)
            self._floor = max(self._floor, min(self._oldest.values()))

    def leave(self, member: int) -> None:
        """``member`` reads no more (its agent has stopped)."""
        with self.lock:
            self._oldest.pop(member, None)


class AgentCore:
    """One vehicle's formation agent state: neighbour history, delays, commands, obstacles.

    Call :meth:`plan` once per tick, in tick order (it advances the seeded delays), then
    make sure the samples it names are present (:meth:`add_sample`), then :meth:`step`.
    ``store``: the samples, when the agents of a process share theirs (default its own).
    """

    def __init__(
        self, scenario: Scenario, sysid: int, airframe: Airframe, store: SampleStore | None = None
    ) -> None:
        if sysid not in scenario.vehicle_ids:
            raise ValueError(f"vehicle {sysid} is not in scenario {scenario.name}")
        self.scenario = scenario
        self.sysid = sysid
        self.airframe = airframe
        self.dt = scenario.period_ms / 1000.0
        ids = scenario.vehicle_ids
        mine = law_links(scenario.adjacency, scenario.gains.collision_scope).of_receiver(
            ids.index(sysid)
        )
        self.senders = [ids[j] for j in mine.sender.tolist()]
        self.consensus_w = mine.consensus
        self.collision_w = mine.collision
        self.logged = [e for e in range(len(self.senders)) if self.consensus_w[e] > 0]
        self.keys = link_keys(
            np.full(len(self.senders), sysid), np.array(self.senders, dtype=np.int64)
        )
        self.delays = LinkDelays(scenario.delay, self.keys, scenario.seed, self.dt)
        self.history_ticks = history_ticks(scenario.delay, self.dt)  # as the batch engine
        # set_link: link index → (from tick, τ, loss), and the history floor it left
        self._changes: dict[int, tuple[int, float, float]] = {}
        self._floor = 0
        self.gains = law_gains(scenario.gains)
        self.store = store if store is not None else SampleStore()
        self.rows = self.store.rows(self.senders)  # the senders' rows of its ring
        self._senders = frozenset(self.senders)
        self.commands: dict[int, FormationCommand] = {}
        self.obstacle_c = np.zeros((0, 3))
        self.obstacle_r = np.zeros(0)
        self.u0 = np.zeros(3)
        self._plan: tuple[int, FloatArray, SampleChoice] | None = None
        self._oldest = 0  # the oldest sample tick the delay rule may still choose
        self.alone: object = None  # its arrays when stepped alone (control.agent_batch)
        from uavlink.control.compiled import airframe_constants  # (imports numba)

        self.airframe_constants: AirframeParams = airframe_constants(airframe)
        self._warm_up()
        self.store.advance({sysid: 0})  # a member from now on, at tick 0

    # -- inputs ---------------------------------------------------------------------------

    def add_sample(self, sender: int, tick: int, p: list[float], v: list[float]) -> bool:
        """Store a neighbour's state sample; False if it is not a neighbour's, or if a sample
        of that tick is stored already (the first one stays: the delay rule picks by tick)."""
        if sender not in self._senders:
            return False
        return self.store.add(sender, tick, p, v)  # (refused when it can no longer be chosen)

    def add_command(self, command: FormationCommand) -> str | None:
        """Hold a formation command; else say why not (None: held, or an identical repeat).

        Refused: a malformed command (:func:`check_command`), one without an offset for a
        vehicle this agent needs, one distinct id too many, and one whose id is held with
        other contents (the first one stays, as the ground station keeps it and
        ``uavlink verify`` replays it)."""
        reason = check_command(command, self.scenario)
        if reason is not None:
            return f"command {command.id}: {reason}"
        missing = [i for i in (self.sysid, *self.senders) if str(i) not in command.offsets]
        if missing:
            return f"command {command.id} has no offset for vehicle {missing[0]}"
        held = self.commands.get(command.id)
        if held is not None:
            return None if held == command else f"command {command.id} differs from the one held"
        if len(self.commands) >= MAX_COMMANDS:
            return f"command {command.id}: more than {MAX_COMMANDS} commands"
        self.commands[command.id] = command
        return None

    def set_obstacles(self, obstacles: Obstacles) -> bool:
        """Use these obstacles from now on; False (and ignored) if malformed."""
        if check_obstacles(obstacles) is not None:
            return False
        self.obstacle_c = np.array([s.c for s in obstacles.spheres], dtype=np.float64).reshape(
            -1, 3
        )
        self.obstacle_r = np.array([s.r for s in obstacles.spheres], dtype=np.float64)
        return True

    def active_command(self, t: float) -> FormationCommand | None:
        """The command with the latest start at or before ``t`` (ties: the higher id)."""
        return active_command(self.commands.values(), t)

    # -- per tick -------------------------------------------------------------------------

    def set_link(self, sender: int, delay_s: float, loss: float) -> str | None:
        """From :attr:`next_tick` on, the link from ``sender`` has the constant delay
        ``delay_s`` and the loss probability ``loss`` instead of the scenario's (a test's
        fault injection, docs/testing.md); None, or why it was refused.

        A longer delay or a loss keeps more history from then on; samples already
        forgotten stay forgotten (the oldest tick the rule may choose never goes back), so
        which samples are chosen depends only on the tick the change takes effect."""
        if sender not in self._senders:
            return f"vehicle {sender} is not a neighbour of vehicle {self.sysid}"
        if not (math.isfinite(delay_s) and 0.0 <= delay_s <= MAX_LINK_DELAY_S):
            return f"delay {delay_s} s: 0 to {MAX_LINK_DELAY_S:g} s"
        if not (math.isfinite(loss) and 0.0 <= loss < 1.0):
            return f"loss {loss}: a probability below 1"
        needed = history_ticks(DelayProfile(tau_s=delay_s, loss=loss), self.dt)
        if needed > self.history_ticks:
            self._floor = self.oldest_tick(self.next_tick)
            self.history_ticks = needed
        self._changes[self.senders.index(sender)] = (self.next_tick, delay_s, loss)
        return None

    def oldest_tick(self, tick: int) -> int:
        return max(0, tick - self.history_ticks + 1, self._floor)

    @property
    def next_tick(self) -> int:
        """The tick :meth:`plan` expects next (ticks come in order, from 0)."""
        return self.delays.tick + 1

    def plan(self, tick: int) -> list[tuple[int, int]]:
        """Advance the delays to ``tick``; return the (sender, sample tick) pairs needed.

        ValueError unless ``tick`` is :attr:`next_tick` (the agent checks ticks first).
        :func:`uavlink.control.agent_batch.plan_agents` plans several cores at once (and
        gives each its sample ticks per link, for :meth:`missing`)."""
        ticks = plan_agents([self], tick)[0].tolist()
        return [(j, s) for j, s in zip(self.senders, ticks, strict=True) if s >= 0]

    def delay_inputs(self, tick: int) -> tuple[FloatArray, FloatArray, int]:
        """Advance the delays to ``tick``: τ per link (at least one period), the loss
        probability per link and the oldest tick the rule may choose (the delay rule's
        inputs, :func:`~uavlink.core.delay.choose_samples`)."""
        tau = np.maximum(self.delays.advance(tick), self.dt)
        losses = np.full(len(tau), self.scenario.delay.loss)
        self.changes_at(tick, tau, losses)
        return tau, losses, self.oldest_tick(tick)

    def changes_at(self, tick: int, tau: FloatArray, loss: FloatArray) -> None:
        """Write :meth:`set_link`'s changes in force at ``tick`` into this agent's ``tau``
        (already at least one period) and ``loss`` per link, in place."""
        for at, (from_tick, delay_s, p) in self._changes.items():
            if tick >= from_tick:
                tau[at], loss[at] = max(delay_s, self.dt), p

    def hold_plan(self, tick: int, tau: FloatArray, choice: SampleChoice, oldest: int) -> None:
        """Hold the delay rule's ``choice`` of ``tick`` (its τ per link, the oldest tick it
        could choose), for :meth:`planned` (the caller advances the store)."""
        self._plan = (tick, tau, choice)
        self._oldest = oldest

    def planned(self, tick: int) -> tuple[FloatArray, SampleChoice, int]:
        """The plan held for ``tick``: τ per link, the choice, the oldest tick."""
        if self._plan is None or self._plan[0] != tick:
            raise RuntimeError(f"AgentCore.step({tick}) without plan({tick})")
        return self._plan[1], self._plan[2], self._oldest

    def missing(self, needed: IntArray | list[tuple[int, int]]) -> list[tuple[int, int]]:
        """The (sender, tick) pairs of ``needed`` (:func:`plan_agents`'s, or pairs) not held."""
        if isinstance(needed, list):  # pairs, as plan() gives them: a sample tick per link
            ticks = np.full(len(self.senders), -1, dtype=np.int64)
            for j, s in needed:
                ticks[self.senders.index(j)] = s
            needed = ticks
        at = np.flatnonzero(needed >= 0)
        if not at.size:
            return []
        absent = at[~self.store.held(self.rows[at], needed[at])]
        return [(self.senders[e], int(needed[e])) for e in absent.tolist()]

    def _warm_up(self) -> None:
        """Compile, or load from the cache, the agents' tick for the argument types
        :meth:`step` passes, before the first tick: a compile inside a lockstep tick would
        hold the vehicle past its setpoint wait."""
        warm_up(self)

    def step(self, tick: int, p: list[float], v: list[float]) -> AgentStep | None:
        """Control law and inversion at ``tick`` for own state ``p``, ``v``; None without a
        command (:func:`uavlink.control.agent_batch.step_agents` steps several at once).

        A needed sample that never arrived (a dead neighbour) falls back to that sender's
        newest older sample, or drops the link for this tick.
        """
        return step_agents([(self, tick, p, v)])[0]
