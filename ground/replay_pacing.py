"""When a replay sends what: pacing by log time, the ``--clock`` ticks, the terminal's keys.

:class:`Pacer` and :class:`ClockTicks` are pure and take time as an argument (the tests
drive them); :func:`wait_until_due` sleeps until a sample is due while it reads the
terminal's keys (space or p: pause/resume, + and -: twice or half the speed, q: stop) and
draws the progress line. :mod:`ground.replay` runs the replay.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from typing import Any, Protocol

from uavlink.bus.keys import relative_topic
from uavlink.bus.messages import Clock, encode
from uavlink.log.walk import check_payload

__all__ = [
    "PAUSE_KEYS",
    "ClockTicks",
    "Keyboard",
    "Pacer",
    "Progress",
    "ReplayCounts",
    "wait_until_due",
]

PAUSE_KEYS = frozenset(" pP")


class ReplayCounts(Protocol):
    """What the progress line shows and ``q`` sets (:class:`ground.replay.ReplaySummary`)."""

    published: int
    mavlink_frames: int
    stopped_by: str


class Pacer:
    """When each sample is due: log-time deltas divided by the rate, from an origin.

    The first sample after :meth:`restart` is due at once and sets the origin
    ``(log time, wall time)``; later ones at ``origin_wall + Δlog / rate``. A pause shifts
    the origin by its length; a rate change re-anchors at the last sample. ``rate=None``:
    everything is due at once (``--max``). Times in seconds, log times in ns.
    """

    def __init__(self, rate: float | None) -> None:
        self.rate = rate
        self._origin: tuple[int, float] | None = None
        self._last_ns: int | None = None
        self.paused_at: float | None = None

    def restart(self) -> None:
        self._origin = None

    def delay(self, log_ns: int, now: float) -> float:
        """Seconds until the sample at ``log_ns`` is due (≤ 0: now); marks it as the last."""
        self._last_ns = log_ns
        if self.rate is None:
            return 0.0
        if self._origin is None:
            self._origin = (log_ns, now)
            return 0.0
        origin_ns, origin_wall = self._origin
        return origin_wall + (log_ns - origin_ns) / 1e9 / self.rate - now

    def pause(self, now: float) -> None:
        if self.paused_at is None:
            self.paused_at = now

    def resume(self, now: float) -> None:
        if self.paused_at is not None and self._origin is not None:
            origin_ns, origin_wall = self._origin
            self._origin = (origin_ns, origin_wall + now - self.paused_at)
        self.paused_at = None

    def set_rate(self, rate: float, now: float) -> None:
        if self.rate is None:
            return
        self.rate = rate
        if self._origin is not None and self._last_ns is not None:
            self._origin = (self._last_ns, now if self.paused_at is None else self.paused_at)


class ClockTicks:
    """``--clock``: the ``clock`` ticks to publish, from the log.

    A log with a ``clock`` channel gives one tick per distinct recorded tick number (its
    ``tick`` and ``final``; ``t`` from the log time). Otherwise (a log without one: a batch
    log from before batch logs had a clock, a recording of a swarm without one) a tick
    is derived from each new ``state`` log time: ``tick`` counts them from the log's start,
    ``t`` = its simulation time. :meth:`feed` sees every message in log-time order (also the
    skipped ones, so tick numbers stay those of the log) and returns the tick's payload
    before which the message must go out, or None.
    """

    def __init__(self, *, recorded: bool, epoch_ns: int) -> None:
        self.recorded = recorded
        self.epoch_ns = epoch_ns
        self.restart()

    def restart(self) -> None:
        self._seen: set[int] = set()
        self._last_ns: int | None = None
        self._next_tick = 0

    def feed(self, topic: str, log_ns: int, data: bytes) -> bytes | None:
        t = (log_ns - self.epoch_ns) / 1e9
        if self.recorded:
            if relative_topic(topic) != "clock":
                return None
            recorded = check_payload("clock", None, data)
            if not isinstance(recorded, Clock):  # left out, as the log walk leaves it out
                return None
            if recorded.tick in self._seen:
                return None
            self._seen.add(recorded.tick)
            return encode(Clock(tick=recorded.tick, t=t, final=recorded.final))
        if not topic.endswith("/state") or (self._last_ns is not None and log_ns <= self._last_ns):
            return None
        self._last_ns = log_ns
        tick, self._next_tick = self._next_tick, self._next_tick + 1
        return encode(Clock(tick=tick, t=t))


class Keyboard:
    """Single keys from a terminal in cbreak mode (restored on exit); inert otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.fd: int | None = None
        self._saved: Any = None
        if enabled and sys.stdin is not None and sys.stdin.isatty():
            self.fd = sys.stdin.fileno()

    def __enter__(self) -> Keyboard:
        if self.fd is not None:
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None and self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def keys(self, timeout_s: float) -> str:
        """Keys typed within ``timeout_s`` (sleeps that long without a terminal)."""
        if self.fd is None:
            if timeout_s > 0:
                time.sleep(timeout_s)
            return ""
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        return os.read(self.fd, 32).decode(errors="replace") if ready else ""


class Progress:
    """One rich status line on stderr (a terminal only, not with --quiet)."""

    def __init__(self, enabled: bool, end_s: float) -> None:
        self._live: Any = None
        self._end_s = end_s  # simulation time of the log's last message
        self._next = 0.0
        if enabled:
            from rich.console import Console
            from rich.live import Live

            console = Console(stderr=True)
            if console.is_terminal:
                self._live = Live("", console=console, transient=True, auto_refresh=False)

    def __enter__(self) -> Progress:
        if self._live is not None:
            self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.stop()

    def update(self, now: float, t_s: float, pacer: Pacer, summary: ReplayCounts) -> None:
        if self._live is None or (now < self._next and pacer.paused_at is None):
            return
        self._next = now + 0.2
        rate = "max" if pacer.rate is None else f"×{pacer.rate:g}"
        state = "  [bold yellow]paused[/] (space: resume)" if pacer.paused_at is not None else ""
        frames = f", {summary.mavlink_frames:,} MAVLink frames" if summary.mavlink_frames else ""
        self._live.update(
            f"[bold]replay[/] t = {t_s:8.2f} / {self._end_s:.2f} s  {rate}  "
            f"{summary.published:,} messages{frames}{state}",
            refresh=True,
        )


def wait_until_due(
    wait_s: float,
    pacer: Pacer,
    keyboard: Keyboard,
    progress: Progress,
    stop: threading.Event,
    summary: ReplayCounts,
    log_ns: int,
    epoch_ns: int,
) -> None:
    """Sleep until a sample is due, handling keys, pauses and the progress line."""
    monotonic = time.monotonic
    deadline = monotonic() + wait_s
    t_s = (log_ns - epoch_ns) / 1e9
    while not stop.is_set():
        now = monotonic()
        progress.update(now, t_s, pacer, summary)
        remaining = deadline - now if pacer.paused_at is None else 0.1
        if keyboard.fd is None and remaining > 0:
            stop.wait(min(remaining, 0.1))  # wakes at once on SIGINT/SIGTERM
            keys = ""
        else:
            keys = keyboard.keys(min(max(remaining, 0.0), 0.1))
        for key in keys:
            now = monotonic()
            if key in PAUSE_KEYS:
                if pacer.paused_at is None:
                    pacer.pause(now)
                else:
                    paused_for = now - pacer.paused_at
                    pacer.resume(now)
                    deadline += paused_for
            elif key in "+=" and pacer.rate is not None:
                pacer.set_rate(pacer.rate * 2, now)
                deadline = now + pacer.delay(log_ns, now)
            elif key == "-" and pacer.rate is not None:
                pacer.set_rate(pacer.rate / 2, now)
                deadline = now + pacer.delay(log_ns, now)
            elif key in "qQ":
                summary.stopped_by = "q pressed"
                stop.set()
        if pacer.paused_at is None and monotonic() >= deadline:
            return
