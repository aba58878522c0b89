"""Lockstep and real-time clocks over Zenoh (docs/swarm.md, "One lockstep tick").

Protocol, all under ``uavlink/<swarm>/``:

- A participant (vehicle, agent, ground station) declares the liveliness token
  ``alive/<role>/<id>`` once it is ready, follows ``clock`` ticks in order, and after
  finishing tick ``k`` publishes ``lockstep/<role>/<id>`` = ``LockstepDone{tick: k}``.
- The clock owner waits until every expected participant is alive, then publishes
  ``clock`` = ``{tick, t}`` for k = 0, 1, …; in lockstep it grants a *window* of W ticks
  at a time: it publishes k … k + W − 1 at once, the ticks before the window's last
  marked ``report: false``, and publishes the next window only when every live
  participant has reported the window's last tick done (W = 1: a barrier every tick).
  Participants report only ticks without ``report: false``. A participant whose token
  disappears is lost: it is reported and no longer waited for, so a dead process never
  hangs the run. The last tick carries ``final: true``.
- In real-time mode the clock publishes tick k at ``k Δt / speed`` of wall time, whatever
  the participants do; a participant that has not reported tick k by then has missed a
  deadline, which the clock counts.

Peer input is validated (docs/swarm.md "Bad input"): a participant takes a ``clock`` tick
only if it is the next one (``last + 1``; an identical repeat is ignored) with a consistent
``t`` (``tick × period`` when the period is known, else later than the last), and counts the
rest in ``bad_clock_messages``. The clock counts a ``clock`` sample from any other session
(``bad_clock_messages``) and takes a ``LockstepDone`` only from an expected participant, on
its own key, for a tick already published; the rest is counted in ``bad_done_messages``. At
the end of a run it publishes its statistics on ``clock/stats`` (the recorder writes them to
the log's ``uavlink.clock`` metadata) and waits, bounded, until the recorder has them.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec

from uavlink.bus.keys import key
from uavlink.bus.messages import Clock, ClockSummary, LockstepDone, decode, encode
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
Role = tuple[str, int]


def participant_key(swarm: str, role: str, ident: int) -> str:
    return key(swarm, f"alive/{role}/{ident}")


def _parse_alive(swarm: str, key_expr: str) -> Role | None:
    prefix = key(swarm, "alive/")
    if not key_expr.startswith(prefix):
        return None
    role, _, ident = key_expr[len(prefix) :].partition("/")
    return (role, int(ident)) if ident.isdigit() else None


class GoneTokens:
    """The ids of ``role`` whose liveliness token (``alive/<role>/<id>``) went away and has
    not come back: participants not worth waiting for (an agent does not wait for the
    samples of a neighbour whose agent or vehicle is gone, a vehicle for the setpoints of
    its gone agent). ``on_change`` runs after each change, in Zenoh's callback thread."""

    def __init__(
        self, session: Any, swarm: str, role: str, on_change: Callable[[], None] | None = None
    ) -> None:
        self.swarm = swarm
        self.role = role
        self.ids: set[int] = set()
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(
            key(swarm, f"alive/{role}/*"), self._on_alive, history=True
        )

    def __contains__(self, ident: object) -> bool:
        return ident in self.ids

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        parsed = _parse_alive(self.swarm, str(sample.key_expr))
        if parsed is None or parsed[0] != self.role:
            return
        if sample.kind == zenoh.SampleKind.DELETE:
            self.ids.add(parsed[1])
        else:
            self.ids.discard(parsed[1])
        if self._on_change is not None:
            self._on_change()

    def undeclare(self) -> None:
        self._sub.undeclare()


class ClockFilter:
    """Which ``clock`` ticks to believe: the next one in order, at a consistent time.

    ``period_s`` (when known): a tick's ``t`` must be ``tick × period_s``; without it, the
    period is inferred from the last tick taken (``t / tick``, from tick 1 on), and before
    that ``t`` must be later than the last tick's. The first tick must be 0, unless ``join_late`` (a
    process that may start mid-run: any first tick; and three consecutive ticks that follow
    one another re-synchronise it, so a forged first tick cannot lock it out for good).
    An identical repeat of the last tick is ignored; everything else refused is counted.
    """

    _RESYNC = 3

    def __init__(self, period_s: float | None = None, *, join_late: bool = False) -> None:
        self.period_s = period_s
        self.join_late = join_late
        self.last: Clock | None = None
        self.bad = 0
        self.joined = False  # the last tick was taken as a (re)start, not as the next one
        self._chain: list[Clock] = []  # join_late: refused ticks that follow one another

    def _time_ok(self, tick: Clock, last: Clock | None) -> bool:
        period = self.period_s
        if period is None and last is not None and last.tick > 0 and last.t > 0:
            period = last.t / last.tick  # the clock's t is tick × period: infer it
        if period is not None:
            return abs(tick.t - tick.tick * period) <= 1e-6 * max(1.0, abs(tick.t))
        return last is None or tick.t > last.t

    def accept(self, tick: Clock) -> bool:
        last = self.last
        if last is not None and tick == last:
            return False  # a repeat
        expected = 0 if last is None else last.tick + 1
        in_order = tick.tick == expected or (last is None and self.join_late)
        if in_order and self._time_ok(tick, last):
            self.last = tick
            self.joined = last is None and tick.tick != 0
            self._chain.clear()
            return True
        if self.join_late and self._time_ok(tick, None):
            chain = self._chain
            if chain and not (tick.tick == chain[-1].tick + 1 and tick.t > chain[-1].t):
                chain.clear()
            chain.append(tick)
            if len(chain) >= self._RESYNC:  # (the ticks before it stay counted as bad)
                self.last = tick
                self.joined = True
                chain.clear()
                return True
        self.bad += 1
        return False


class Participant:
    """A process's side of the clock: liveliness, the tick queue and done reports.

    ``ident``: the participant's id, or the ids of the several participants of one role a
    process hosts (``uavlink vehicle --sysid 1-4``): they share one subscription to the
    clock, and each has its own liveliness token, tick queue and done reports (the
    methods' ``ident``; default the first). :meth:`member` binds one of them.
    ``period_s``: the tick period, when the participant knows it (ticks at another time are
    refused); ``join_late``: the participant may start after tick 0 (see :class:`ClockFilter`).
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        role: str,
        ident: int | Sequence[int],
        *,
        period_s: float | None = None,
        join_late: bool = False,
    ) -> None:
        self.session = session
        self.swarm = swarm
        self.role = role
        self.idents = (ident,) if isinstance(ident, int) else tuple(ident)
        if not self.idents:
            raise ValueError("a participant needs at least one id")
        self.ident = self.idents[0]
        self._ticks: dict[int, deque[Clock]] = {i: deque() for i in self.idents}
        # ticks inside a window: not reported done (per member, until it reaches them)
        self._silent: dict[int, set[int]] = {i: set() for i in self.idents}
        self._cond = threading.Condition()
        self._done_pubs = {
            i: declare_publisher(session, key(swarm, f"lockstep/{role}/{i}")) for i in self.idents
        }
        self._sub = session.declare_subscriber(key(swarm, "clock"), self._on_clock)
        self._tokens: dict[int, Any] = {}
        self._filter = ClockFilter(period_s, join_late=join_late)
        self._bad_decode = 0
        self.bad_clock_messages = 0  # ticks that did not decode or were refused
        self._last = dict.fromkeys(self.idents, -1)  # per member, the newest tick it took
        self.last_tick_time = 0.0  # the newest tick's time any member took
        self.on_tick: Callable[[Clock], None] | None = None  # called from Zenoh's thread

    def _on_clock(self, sample: Any) -> None:
        try:
            tick = decode(sample.payload.to_bytes(), Clock)
        except msgspec.MsgspecError:
            with self._cond:
                self._bad_decode += 1
                self.bad_clock_messages = self._bad_decode + self._filter.bad
            return
        with self._cond:
            accepted = self._filter.accept(tick)
            self.bad_clock_messages = self._bad_decode + self._filter.bad
            if not accepted:
                return
            silent = not tick.report and not tick.final
            for ident in self.idents:
                if silent:
                    self._silent[ident].add(tick.tick)
                self._ticks[ident].append(tick)
            self._cond.notify_all()
        if self.on_tick is not None:
            self.on_tick(tick)

    def member(self, ident: int) -> Member:
        """The participant ``ident`` of this process, as an object of its own."""
        if ident not in self._ticks:
            raise ValueError(f"{self.role} {ident} is not hosted here ({list(self.idents)})")
        return Member(self, ident)

    def ready(self, ident: int | None = None) -> None:
        """Declare the liveliness token: the clock may count on this participant now."""
        ident = self.ident if ident is None else ident
        if ident not in self._tokens:
            self._tokens[ident] = self.session.liveliness().declare_token(
                participant_key(self.swarm, self.role, ident)
            )

    def next_tick(self, timeout_s: float | None = None, ident: int | None = None) -> Clock | None:
        """The next tick (in order, skipping repeats), or None on timeout."""
        ident = self.ident if ident is None else ident
        queue = self._ticks[ident]
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            while True:
                while queue:
                    tick = queue.popleft()
                    if tick.tick > self._last[ident]:
                        self._last[ident] = tick.tick
                        self.last_tick_time = max(self.last_tick_time, tick.t)
                        return tick
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def done(self, tick: int, deadline_misses: int = 0, ident: int | None = None) -> None:
        """Report ``tick`` done, unless the clock marked it as inside a window."""
        ident = self.ident if ident is None else ident
        with self._cond:
            silent = self._silent[ident]
            if tick in silent:
                silent.discard(tick)
                return
            t = self.last_tick_time
        msg = LockstepDone(role=self.role, id=ident, tick=tick, deadline_misses=deadline_misses)
        self._done_pubs[ident].put(encode(msg), attachment=sim_time_attachment(t))

    def leave(self, ident: int) -> None:
        """Withdraw one member's token (it has stopped; the clock no longer waits for it)."""
        token = self._tokens.pop(ident, None)
        if token is not None:
            _undeclare(token)

    def close(self) -> None:
        for entity in (*self._tokens.values(), self._sub, *self._done_pubs.values()):
            _undeclare(entity)
        self._tokens.clear()


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except Exception:  # the session may already be closed
        log.debug("undeclare failed", exc_info=True)


@dataclass(frozen=True)
class Member:
    """One participant of a :class:`Participant` that hosts several: its methods, bound."""

    group: Participant
    ident: int

    @property
    def bad_clock_messages(self) -> int:
        return self.group.bad_clock_messages

    def ready(self) -> None:
        self.group.ready(self.ident)

    def next_tick(self, timeout_s: float | None = None) -> Clock | None:
        return self.group.next_tick(timeout_s, self.ident)

    def done(self, tick: int, deadline_misses: int = 0) -> None:
        self.group.done(tick, deadline_misses, self.ident)

    def close(self) -> None:
        self.group.leave(self.ident)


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

    def summary(self) -> ClockSummary:
        return ClockSummary(
            ticks_published=self.ticks_published,
            deadline_misses=self.deadline_misses,
            lost=[f"{role} {ident}" for role, ident in self.lost],
            bad_clock_messages=self.bad_clock_messages,
            bad_done_messages=self.bad_done_messages,
            wall_s=max(0.0, self.wall_s),
        )


class LockstepClock:
    """The clock owner. ``run()`` publishes ticks 0 … ``ticks`` and returns statistics.

    ``expected`` participants must all be alive before tick 0 (``start_timeout_s``).
    ``tick_timeout_s`` bounds, per tick of a lockstep window, how long the window waits for
    a live participant that does not answer (counted as a deadline miss, reported, then the
    clock moves on).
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
        self.on_tick = on_tick
        self.on_lost = on_lost
        self.stats = ClockStats()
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
            self._done[role] = max(self._done.get(role, -1), done.tick)
            self._misses[role] = done.deadline_misses
            self._cond.notify_all()

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        role = _parse_alive(self.swarm, str(sample.key_expr))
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
        return {r for r in self._alive if r in self.expected and self._done.get(r, -1) < tick}

    def run(self) -> ClockStats:
        started = time.monotonic()
        window_start = 0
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
            if report and not self.realtime:
                self._wait_done(k, ticks=k - window_start + 1)
                window_start = k + 1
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
        if not self._stop.is_set():
            self.publish_stats()
        return self.stats

    def publish_stats(self, timeout_s: float = 10.0) -> bool:
        """Publish the statistics on ``clock/stats`` and wait (bounded) until a running
        recorder has written them; False if one did not within ``timeout_s``."""
        with self._cond:
            summary = self.stats.summary()
        t = max(0, self.current_tick) * self.period_ms / 1000.0
        self._stats_pub.put(encode(summary), attachment=sim_time_attachment(t))
        return wait_recorded(self.session, self.swarm, timeout_s)

    def _wait_done(self, k: int, count_misses: bool = True, ticks: int = 1) -> None:
        """Wait until every live participant has reported ``k``, at most the tick timeout
        for each of the ``ticks`` ticks they fly to get there (a window's)."""
        timeout_s = self.tick_timeout_s * ticks
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._stop.is_set():
                waiting = self._waiting_for(k)
                if not waiting:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    if count_misses:
                        self.stats.deadline_misses += len(waiting)
                    names = ", ".join(f"{r[0]} {r[1]}" for r in sorted(waiting))
                    log.warning(
                        "tick %d: no answer from %s within %.1f s; moving on", k, names, timeout_s
                    )
                    return
                self._cond.wait(min(remaining, 0.5))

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
            _undeclare(entity)
