"""Clocks that decide when a process's next control tick happens.

How the vehicle loop uses them: docs/vehicle.md, "Main loop and clocks".

A process loop is written against :class:`Clock` only::

    t = clock.now()
    while running:
        t_next = t + period
        while (wait := clock.time_until(t_next)) > 0:
            serve_io(timeout=wait)          # receive datagrams, feed the endpoint
        advance_physics_to(t_next)
        frames = endpoint.tick(t_next, ...)
        clock.tick_done(t_next)
        t = t_next

``time_until`` is the *wall-clock* time (seconds) the loop may block on I/O before the
simulation time ``t`` is due, ``0.0`` once it is. Three implementations follow that
contract: :class:`RealTimeClock` paces simulation time by the wall clock times a speed
factor; :class:`SteppedClock` is due at once (as fast as possible, deterministic, for
tests and benchmarks); a lockstep clock (Zenoh ticks, a later issue) answers "not yet,
poll again" until its owner grants the tick and reports ``tick_done`` back. The loop and
the MAVLink endpoint never know which one they run on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

__all__ = ["Clock", "RealTimeClock", "SteppedClock"]


@runtime_checkable
class Clock(Protocol):
    """Simulation time source and pacing policy of a process loop."""

    def now(self) -> float:
        """Current simulation time in seconds."""
        ...

    def time_until(self, t: float) -> float:
        """Wall seconds the caller may wait before simulation time ``t`` is due (0 if due)."""
        ...

    def tick_done(self, t: float) -> None:
        """The process finished its tick at simulation time ``t`` (lockstep reports it)."""
        ...


class RealTimeClock:
    """Simulation time = ``start + speed × (wall − wall_at_start)``, re-anchored if far behind.

    Pacing is absolute (anchored to the start), so rounding never accumulates. If the
    process falls more than ``max_lag_s`` of simulation time behind (it cannot keep up
    with ``speed``), the anchor moves instead of bursting to catch up; ``overruns``
    counts those events.
    """

    def __init__(
        self,
        speed: float = 1.0,
        start_s: float = 0.0,
        *,
        max_lag_s: float = 1.0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed!r}")
        self.speed = float(speed)
        self._wall = wall
        self._wall0 = wall()
        self._sim0 = float(start_s)
        self._max_lag_s = max_lag_s
        self.overruns = 0

    def now(self) -> float:
        return self._sim0 + (self._wall() - self._wall0) * self.speed

    def time_until(self, t: float) -> float:
        ahead = t - self.now()
        if ahead < -self._max_lag_s:
            # Too far behind: pretend t is now (drop the backlog) and count it.
            self._sim0 = t
            self._wall0 = self._wall()
            self.overruns += 1
            return 0.0
        return max(ahead / self.speed, 0.0)

    def tick_done(self, t: float) -> None:
        return None


class SteppedClock:
    """A manual clock: time moves only when a tick is asked for (or :meth:`advance` is called).

    ``time_until(t)`` jumps the clock to ``t`` and answers 0, so a loop over this clock
    runs as fast as the CPU allows and is deterministic. Tests drive it directly.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)
        self.ticks_done = 0

    def now(self) -> float:
        return self._t

    def advance(self, dt_s: float) -> float:
        self._t += dt_s
        return self._t

    def time_until(self, t: float) -> float:
        self._t = max(self._t, t)
        return 0.0

    def tick_done(self, t: float) -> None:
        self.ticks_done += 1
