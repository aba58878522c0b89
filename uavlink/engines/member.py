"""A host of a multi-host run that does not run the services (docs/multihost.md): it follows
the swarm clock of the services host from afar and ends with the run.

Its launcher hosts a router joined to the other hosts' routers and runs only its vehicles
and agents. It runs no clock: it listens to ``clock`` (the same ticks its children take,
checked by the same :class:`~uavlink.bus.lockstep.ClockFilter`) and to the services host's
recorder token ``alive/recorder/0``, and it ends

- with the run: after the final tick its agents end by themselves (bounded), its vehicles
  are stopped;
- when the services host is gone (its recorder token went away before the final tick, or
  never came within the start timeout): unclean, instead of hanging;
- when a child exits before the first tick (a start-up failure), or on Ctrl-C.

A vehicle or agent that exits mid-run is a lost participant (the services host's clock
stops waiting for it, docs/swarm.md "Faults"); the others fly on.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from uavlink.bus.keys import key
from uavlink.bus.lockstep import ClockFilter
from uavlink.bus.messages import Clock, decode
from uavlink.engines.children import SELF_STOP_WAIT_S, Child, stop_all
from uavlink.scenario import Scenario

__all__ = ["MemberOutcome", "follow_services"]

POLL_S = 0.2


@dataclass
class MemberOutcome:
    """How a member host's part of the run went."""

    ticks: int  # the last tick it saw (-1: none)
    wall_s: float
    final: bool  # the final tick came
    exit_codes: dict[str, int | None]
    failure: str | None = None  # why it ended before the final tick
    lost: list[str] = field(default_factory=list)  # "agent 2 at tick 150 (exit -9)"
    failed: dict[str, int | None] = field(default_factory=dict)  # children that did not exit 0
    tails: dict[str, str] = field(default_factory=dict)
    bad_clock_messages: int = 0


class _Follower:
    """What a member host hears of the services host (written from Zenoh's threads)."""

    def __init__(self, period_s: float) -> None:
        self._filter = ClockFilter(period_s, join_late=True)
        self._lock = threading.Lock()
        self.tick = -1
        self.final = threading.Event()
        self.services_seen = False
        self.services_gone = False
        self.bad = 0

    def on_clock(self, sample: Any) -> None:
        try:
            tick = decode(sample.payload.to_bytes(), Clock)
        except msgspec.MsgspecError:
            with self._lock:
                self.bad += 1
            return
        with self._lock:
            if not self._filter.accept(tick):
                self.bad = self._filter.bad
                return
            self.tick = tick.tick
        if tick.final:
            self.final.set()

    def on_recorder(self, sample: Any) -> None:
        import zenoh

        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.services_seen = True
            elif self.services_seen:
                self.services_gone = True


def _roles(child: Child) -> str:
    role, _, ids = child.name.partition("-")
    return f"{role.rstrip('s')} {ids}"


def follow_services(
    session: Any,
    swarm: str,
    scenario: Scenario,
    children: list[Child],
    interrupted: threading.Event,
    start_timeout_s: float,
    progress: Callable[[int, int], None] | None = None,
) -> MemberOutcome:
    """Watch the run from this host until it ends (module docstring); then stop the
    children and say how it went."""
    started = time.monotonic()
    follower = _Follower(scenario.period_ms / 1000.0)
    subscriptions = [
        session.declare_subscriber(key(swarm, "clock"), follower.on_clock),
        session.liveliness().declare_subscriber(
            key(swarm, "alive/recorder/0"), follower.on_recorder, history=True
        ),
    ]
    failure: str | None = None
    exited_at: dict[str, int] = {}
    try:
        while not interrupted.is_set() and not follower.final.is_set():
            tick = follower.tick
            if follower.services_gone:
                failure = f"the services host went away at tick {tick}"
                break
            if not follower.services_seen and time.monotonic() - started > start_timeout_s:
                failure = f"no services host (its recorder) within {start_timeout_s:g} s"
                break
            for child in children:
                if child.name in exited_at or child.alive():
                    continue
                exited_at[child.name] = tick
                if tick < 0 and failure is None:
                    failure = f"{child.name} exited ({child.proc.returncode}) during start-up"
            if failure is not None:
                break
            if all(name in exited_at for name in (c.name for c in children)):
                failure = f"every process of this host exited (at tick {tick})"
                break
            if progress is not None and tick >= 0:
                progress(tick, scenario.ticks)
            interrupted.wait(POLL_S)
    finally:
        for subscription in subscriptions:
            with contextlib.suppress(Exception):  # the session may be closing already
                subscription.undeclare()
    if follower.final.is_set():
        # Agents end by themselves after the final tick (their close waits, bounded, for
        # the recorder on the services host); vehicles run until stopped.
        deadline = time.monotonic() + SELF_STOP_WAIT_S
        for child in children:
            if child.name.startswith("agent"):
                child.wait(max(0.0, deadline - time.monotonic()))
    codes = stop_all(children, grace_s=15.0)
    lost = [
        f"{_roles(c)} at tick {exited_at[c.name]}"
        + (f" (exit {codes.get(c.name)})" if codes.get(c.name) else "")
        for c in children
        if c.name in exited_at and exited_at[c.name] >= 0
    ]
    return MemberOutcome(
        ticks=follower.tick,
        wall_s=time.monotonic() - started,
        final=follower.final.is_set(),
        exit_codes=codes,
        failure=failure,
        lost=lost,
        failed={c.name: codes.get(c.name) for c in children if not c.stopped_as_asked()},
        tails={c.name: c.tail() for c in children if not c.stopped_as_asked()},
        bad_clock_messages=follower.bad,
    )
