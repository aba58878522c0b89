"""Lockstep and real-time clocks over Zenoh (docs/swarm.md, "One lockstep tick").

Protocol, all under ``uavlink/<swarm>/``:

- A participant (vehicle, agent, ground station; :mod:`uavlink.bus.participant`) declares
  the liveliness token ``alive/<role>/<id>`` once it is ready, follows ``clock`` ticks in
  order, and after finishing tick ``k`` publishes ``lockstep/<role>/<id>`` =
  ``LockstepDone{tick: k}``.
- The clock owner waits until every expected participant is alive, then publishes
  ``clock`` = ``{tick, t}`` for k = 0, 1, …; in lockstep it grants a *window* of W ticks
  at a time: it publishes k … k + W − 1 at once, the ticks before the window's last
  marked ``report: false``, and publishes the next window only when every live
  participant has reported the window's last tick done (W = 1: a barrier every tick).
  Participants report only ticks without ``report: false``. The last tick carries
  ``final: true``.
- Lockstep is lockstep: a live participant is waited for however long it takes (a process
  stopped or starved delays the run, it never changes it; every ``tick_timeout_s`` of
  waiting is logged). A participant whose token disappears (it died, or its session
  missed its Zenoh lease) is lost: a fault, reported and no longer waited for, so a dead
  process never hangs the run. A swarm in which nobody has reported anything for
  ``stall_timeout_s`` has stalled: the clock ends the run and says so (a fault).
- In real-time mode the clock publishes tick k at ``k Δt / speed`` of wall time, whatever
  the participants do; a participant that has not reported tick k by then has missed a
  deadline, which the clock counts.

At the end of a run the clock publishes its statistics on ``clock/stats`` (the recorder
writes them to the log's ``uavlink.clock`` metadata): with ``deterministic`` (a lockstep run
without a fault: nobody lost, no stall, no participant that flew a tick without its input)
and the ``faults`` that made it not so. It waits, bounded, until the recorder has them.

Peer input is validated (docs/swarm.md "Bad input"): participants filter ticks
(:class:`~uavlink.bus.clock_filter.ClockFilter`); the clock counts a ``clock`` sample from
any other session (``bad_clock_messages``) and takes a ``LockstepDone`` only from an
expected participant, on its own key, for a tick already published; the rest is counted in
``bad_done_messages``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from uavlink.bus.clock_filter import ClockFilter
from uavlink.bus.gone import GoneTokens, Role, parse_alive, participant_key
from uavlink.bus.keys import key
from uavlink.bus.messages import Clock, ClockSummary, LockstepDone, decode, encode
from uavlink.bus.participant import Member, Participant, undeclare
from uavlink.bus.session import declare_publisher, sim_time_attachment, wait_recorded

__all__ = [
    "ClockFilter",
    "ClockStats",
    "GoneTokens",
    "LockstepClock",
    "Member",
    "Participant",
    "participant_key",
]

log = logging.getLogger("uavlink.bus.lockstep")


@dataclass
class ClockStats:
    ticks_published: int = 0
    deadline_misses: int = 0
    lost: list[Role] = field(default_factory=list)
    wall_s: float = 0.0
    # Peer input refused (docs/swarm.md "Bad input"): ``clock`` samples from another session,
    # and ``lockstep`` reports that did not decode, came from no expected participant, on
    # another participant's key, or for a tick not yet published.
    bad_clock_messages: int = 0
    bad_done_messages: int = 0
    realtime: bool = False
    lost_at: dict[Role, int] = field(default_factory=dict)  # the tick each was lost at
    # The deadline misses each participant reported (a tick it flew without an input it
    # waits for: a lockstep vehicle of an external agent, an agent whose vehicle is gone).
    participant_misses: dict[Role, int] = field(default_factory=dict)
    stalled: str | None = None  # "tick 40: no report from vehicle 1 (agent 1, …) for 60 s"
    longest_wait_s: float = 0.0  # the longest a lockstep window waited for its reports
    # What the run's guest gateway denied by then, "guest put _flush/*" -> count
    # (docs/security.md "Denials are counted"): asked of ``LockstepClock.denied`` at the end.
    denied: dict[str, int] = field(default_factory=dict)

    def faults(self) -> list[str]:
        """What makes this run not a clean deterministic one, in plain sentences (a
        real-time run is not deterministic by design, without a fault)."""
        out = [f"{r} {i} lost at tick {self.lost_at.get((r, i), -1)}" for r, i in self.lost]
        if self.stalled:
            out.append(f"the swarm stalled at {self.stalled}")
        return out + self.flown_without_input()

    def flown_without_input(self) -> list[str]:
        """Lockstep participants (not lost) that reported deadline misses: ticks flown
        without an input they wait for (real time: none, misses are its nature)."""
        return [
            f"{r} {i} missed {n} deadline(s) (flew a tick without its input)"
            for (r, i), n in sorted(self.participant_misses.items())
            if n and not self.realtime and (r, i) not in self.lost
        ]

    def summary(self) -> ClockSummary:
        faults = self.faults()
        return ClockSummary(
            ticks_published=self.ticks_published,
            deadline_misses=self.deadline_misses,
            lost=[f"{role} {ident}" for role, ident in self.lost],
            bad_clock_messages=self.bad_clock_messages,
            bad_done_messages=self.bad_done_messages,
            wall_s=max(0.0, self.wall_s),
            clock="realtime" if self.realtime else "lockstep",
            deterministic=not self.realtime and not faults,
            faults=faults[:64],
            denied=dict(list(self.denied.items())[:1024]),
        )


class LockstepClock:
    """The clock owner. ``run()`` publishes ticks 0 … ``ticks`` and returns statistics.

    ``expected`` participants must all be alive before tick 0 (``start_timeout_s``).
    ``tick_timeout_s``: in lockstep, how often a window still waiting for a live participant
    says so (it goes on waiting: lockstep is lockstep); in real time, how long the final
    tick waits. ``stall_timeout_s``: a lockstep swarm in which no participant has reported
    anything for that long has stalled: the run ends (:attr:`ClockStats.stalled`).
    ``speed``: real time publishes tick k at k·Δt/``speed`` of wall time (None: 1). In
    lockstep it is a pace, not a deadline: tick k is published no earlier than that and
    still only when every participant has reported the ticks before it, so a paced run
    logs what an unpaced one does, at a pace a person or a viewer can follow (None: as
    fast as the participants answer).
    ``window``: ticks granted at once in lockstep (real time paces every tick: 1).
    ``hold``: publish no tick until :meth:`release` allows it (lockstep only): the swarm
    waits at t = 0, flies the ticks released, every participant reports the last of them,
    and it waits again (:meth:`wait_held`; ``uavlink.testing``'s swarm ``advance``). Where it
    is held changes no result: participants wait for ticks by their number.
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        *,
        period_ms: int,
        ticks: int,
        expected: Iterable[Role],
        realtime: bool = False,
        speed: float | None = None,
        start_timeout_s: float = 60.0,
        tick_timeout_s: float = 10.0,
        stall_timeout_s: float = 60.0,
        window: int = 1,
        on_tick: Callable[[int, float], None] | None = None,
        on_lost: Callable[[Role, int], None] | None = None,
        hold: bool = False,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be at least one tick, got {window}")
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        if hold and realtime:
            raise ValueError("a real-time clock cannot be held")
        self.window = 1 if realtime else window
        self.session = session
        self.swarm = swarm
        self.period_ms = period_ms
        self.ticks = ticks
        self.expected = set(expected)
        self.realtime = realtime
        self.speed = 1.0 if realtime and speed is None else speed
        self.start_timeout_s = start_timeout_s
        self.tick_timeout_s = tick_timeout_s
        self.stall_timeout_s = stall_timeout_s
        self._progress_at = time.monotonic()  # the last report taken (or window published)
        self.on_tick = on_tick
        self.on_lost = on_lost
        self.stats = ClockStats(realtime=realtime)
        # The denials to publish with the statistics (the launcher's guest gateway's count).
        self.denied: Callable[[], dict[str, int]] = dict
        self._cond = threading.Condition()
        self._alive: set[Role] = set()
        self._ever_alive: set[Role] = set()
        self._done: dict[Role, int] = {}
        self._misses: dict[Role, int] = {}
        self._stop = threading.Event()
        import zenoh

        self._pub = declare_publisher(session, key(swarm, "clock"))
        self._stats_pub = declare_publisher(session, key(swarm, "clock/stats"))
        self._done_sub = session.declare_subscriber(key(swarm, "lockstep/**"), self._on_done)
        # There is one clock: a tick from any other session is forged (or a second clock).
        self._forged_sub = session.declare_subscriber(
            key(swarm, "clock"), self._on_forged_clock, allowed_origin=zenoh.Locality.REMOTE
        )
        self._alive_sub = session.liveliness().declare_subscriber(
            key(swarm, "alive/**"), self._on_alive, history=True
        )
        self.current_tick = -1
        self._finished = False
        self._limit: int | None = -1 if hold else None  # the last tick it may publish
        self._held_at: int | None = None  # the tick it waits to publish, while held

    def release(self, last_tick: int) -> None:
        """A held clock may publish ticks up to ``last_tick`` (it never goes back)."""
        with self._cond:
            if self._limit is None:
                raise RuntimeError("this clock is not held")
            self._limit = max(self._limit, min(last_tick, self.ticks))
            self._cond.notify_all()

    def wait_held(self, timeout_s: float) -> int | None:
        """Wait until a held clock has flown every released tick (each participant reported
        the last) and waits for the next release; the next tick it would publish, or None
        on timeout, once stopped, or once past the final tick."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                limit, held = self._limit, self._held_at
                if limit is not None and held is not None and held == limit + 1:
                    return held
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set() or self._finished:
                    return None
                self._cond.wait(min(remaining, 0.2))

    def _wait_for_release(self, k: int) -> None:
        with self._cond:
            self._held_at = k
            self._cond.notify_all()
            while self._limit is not None and k > self._limit and not self._stop.is_set():
                self._cond.wait(0.5)
            self._held_at = None

    def _on_forged_clock(self, sample: Any) -> None:
        with self._cond:
            self.stats.bad_clock_messages += 1
            first = self.stats.bad_clock_messages == 1
        if first:
            log.warning("a clock tick from another session (ignored; further ones only counted)")

    def _on_done(self, sample: Any) -> None:
        try:
            done = decode(sample.payload.to_bytes(), LockstepDone)
        except msgspec.MsgspecError:
            done = None
        with self._cond:
            role = (done.role, done.id) if done is not None else None
            if (
                done is not None
                and self._finished
                and role in self.expected
                and done.tick > self.current_tick
            ):
                return  # beyond the final tick (a vehicle reports the step it still takes)
            if (
                done is None
                or role not in self.expected
                or str(sample.key_expr) != key(self.swarm, f"lockstep/{done.role}/{done.id}")
                or done.tick > self.current_tick
            ):
                self.stats.bad_done_messages += 1
                if self.stats.bad_done_messages == 1:
                    log.warning("a bad lockstep report (ignored; further ones only counted)")
                return
            assert role is not None
            if role in self.stats.lost:
                return  # lost is lost: it is no longer waited for, whatever it says now
            self._done[role] = max(self._done.get(role, -1), done.tick)
            self._misses[role] = done.deadline_misses
            self.stats.participant_misses[role] = done.deadline_misses
            self._progress_at = time.monotonic()
            self._cond.notify_all()

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        role = parse_alive(self.swarm, str(sample.key_expr))
        if role is None:
            return
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(role)
                self._ever_alive.add(role)
            else:
                self._alive.discard(role)
                # participants leaving after the last tick, or once the clock is stopped
                # (the run ends early: they are stopped), are not lost
                if self._finished or self._stop.is_set():
                    return
                if role in self._ever_alive and role not in self.stats.lost:
                    self.stats.lost.append(role)
                    self.stats.lost_at[role] = self.current_tick
                    log.warning(
                        "participant %s %d lost at tick %d", role[0], role[1], self.current_tick
                    )
                    if self.on_lost is not None:
                        self.on_lost(role, self.current_tick)
            self._cond.notify_all()

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def wait_for_participants(self) -> set[Role]:
        """Block until every expected participant is alive; return the missing ones on timeout."""
        deadline = time.monotonic() + self.start_timeout_s
        with self._cond:
            while not self.expected <= self._alive and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(min(remaining, 0.5))
            return self.expected - self._alive

    def _waiting_for(self, tick: int) -> set[Role]:
        lost = self.stats.lost
        return {
            r
            for r in self._alive
            if r in self.expected and r not in lost and self._done.get(r, -1) < tick
        }

    def run(self) -> ClockStats:
        started = time.monotonic()
        for k in range(self.ticks + 1):
            if self._limit is not None:
                self._wait_for_release(k)
            if self._stop.is_set():
                break
            self.current_tick = k
            t = k * self.period_ms / 1000.0
            if self.speed is not None:  # real time, or a paced lockstep
                delay = started + t / self.speed - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
            if self.realtime:
                with self._cond:
                    late = self._waiting_for(k - 1) if k > 0 else set()
                self.stats.deadline_misses += len(late)
            if k == self.ticks:
                with self._cond:  # from the final tick on, leaving is not being lost
                    self._finished = True
            # The window's last tick is reported: it ends where k + 1 is a multiple of W.
            # Held, the last released tick is reported too, so the swarm is at rest there.
            report = self.realtime or (k + 1) % self.window == 0 or k in (self.ticks, self._limit)
            self._pub.put(
                encode(Clock(tick=k, t=t, final=k == self.ticks, report=report)),
                attachment=sim_time_attachment(t),
            )
            self.stats.ticks_published += 1
            if self.on_tick is not None:
                self.on_tick(k, t)
            if report and not self.realtime and not self._wait_window(k):
                break  # stalled (or stopped)
        if self.realtime and not self._stop.is_set():
            # The last tick has no next tick to be late for: who has not finished it within a
            # period is late (counted as at every tick), and is then waited for like a lockstep
            # tick, so that a swarm behind the wall clock still logs its final samples.
            with self._cond:
                self._cond.wait_for(
                    lambda: not self._waiting_for(self.ticks),
                    timeout=self.period_ms / 1000.0 / (self.speed or 1.0),
                )
                self.stats.deadline_misses += len(self._waiting_for(self.ticks))
            self._wait_done(self.ticks, count_misses=False)
        self.stats.wall_s = time.monotonic() - started
        if not self._stop.is_set() or self.stats.stalled:
            self.publish_stats()
        return self.stats

    def publish_stats(self, timeout_s: float = 10.0) -> bool:
        """Publish the statistics on ``clock/stats`` and wait (bounded) until a running
        recorder has written them; False if one did not within ``timeout_s``."""
        try:
            denied = self.denied()
        except Exception:  # (a count that cannot be read is not a reason to lose the stats)
            denied = {}
        with self._cond:
            self.stats.denied = denied
            summary = self.stats.summary()
        t = max(0, self.current_tick) * self.period_ms / 1000.0
        self._stats_pub.put(encode(summary), attachment=sim_time_attachment(t))
        return wait_recorded(self.session, self.swarm, timeout_s)

    def _wait_done(self, k: int, count_misses: bool = True) -> None:
        """Real time, after the final tick: wait until every live participant has reported
        ``k``, at most the tick timeout."""
        deadline = time.monotonic() + self.tick_timeout_s
        with self._cond:
            while not self._stop.is_set():
                waiting = self._waiting_for(k)
                if not waiting:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    if count_misses:
                        self.stats.deadline_misses += len(waiting)
                    log.warning("tick %d: no answer from %s within %.1f s; moving on",
                                k, _names(waiting), self.tick_timeout_s)  # fmt: skip
                    return
                self._cond.wait(min(remaining, 0.5))

    def _wait_window(self, k: int) -> bool:
        """Lockstep: wait until every live participant has reported ``k`` (the window's
        last tick), however long that takes; False if the clock was stopped or the swarm
        stalled (nobody reported anything for ``stall_timeout_s``: ``stats.stalled``)."""
        start = time.monotonic()
        next_note = start + self.tick_timeout_s
        with self._cond:
            self._progress_at = max(self._progress_at, start)
            while not self._stop.is_set():
                waiting = self._waiting_for(k)
                now = time.monotonic()
                self.stats.longest_wait_s = max(self.stats.longest_wait_s, now - start)
                if not waiting:
                    return True
                if now - self._progress_at >= self.stall_timeout_s:
                    self.stats.stalled = (
                        f"tick {k}: no report from anybody for {self.stall_timeout_s:g} s"
                        f" (waiting for {_names(waiting)})"
                    )
                    log.error("the swarm stalled at %s; ending the run", self.stats.stalled)
                    self._stop.set()
                    return False
                if now >= next_note:
                    next_note = now + self.tick_timeout_s
                    log.warning("tick %d: still waiting for %s after %.0f s (a stalled process"
                                " delays the run; it does not change it)", k, _names(waiting),
                                now - start)  # fmt: skip
                self._cond.wait(min(0.5, max(0.01, next_note - now)))
            return False

    def participant_misses(self) -> dict[Role, int]:
        with self._cond:
            return dict(self._misses)

    def close(self) -> None:
        for entity in (
            self._alive_sub,
            self._forged_sub,
            self._done_sub,
            self._stats_pub,
            self._pub,
        ):
            undeclare(entity)


def _names(roles: Iterable[Role]) -> str:
    return ", ".join(f"{r} {i}" for r, i in sorted(roles))
