"""The lockstep clock over a real Zenoh router: the final tick of a real-time run.

A real-time swarm behind the wall clock finishes its last tick late. The clock must wait
for it (counting it late, as at every other tick) rather than let the run end and the
processes be stopped before their final samples are published and logged.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from uavlink.bus import ZenohOptions, zenoh_config
from uavlink.lockstep import LockstepClock, Participant

TICKS = 3  # 0.2 s apart: ample for an in-process participant on a loaded machine


@pytest.fixture
def sessions(router: str) -> Iterator[tuple[Any, Any, str]]:
    """The clock's session, a participant's session, and a swarm name of this test's own."""
    swarm = f"ls-{uuid.uuid4().hex[:8]}"
    opened = [
        zenoh.open(zenoh_config(ZenohOptions(swarm=swarm, mode="client", connect=(router,))))
        for _ in range(2)
    ]
    yield opened[0], opened[1], swarm
    for session in opened:
        session.close()


def _participant(
    session: Any, swarm: str, final_after_s: float | None
) -> tuple[dict[str, float], threading.Thread]:
    """An agent that answers each tick at once, the final one after ``final_after_s``
    (``None``: never); the dict gets the wall time it answered the final tick."""
    answered: dict[str, float] = {}
    participant = Participant(session, swarm, "agent", 1)

    def run() -> None:
        participant.ready()
        while True:
            tick = participant.next_tick(timeout_s=10.0)
            if tick is None:
                return
            if tick.final:
                if final_after_s is not None:
                    time.sleep(final_after_s)
                    participant.done(tick.tick)
                    answered["final"] = time.monotonic()
                return
            participant.done(tick.tick)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return answered, thread


def _clock(session: Any, swarm: str, tick_timeout_s: float) -> LockstepClock:
    clock = LockstepClock(
        session, swarm, period_ms=200, ticks=TICKS, expected={("agent", 1)},
        realtime=True, speed=1.0, start_timeout_s=10.0, tick_timeout_s=tick_timeout_s,
    )  # fmt: skip
    assert clock.wait_for_participants() == set()
    return clock


def test_realtime_clock_waits_for_a_late_final_tick(sessions: tuple[Any, Any, str]) -> None:
    clock_session, agent_session, swarm = sessions
    answered, agent = _participant(agent_session, swarm, final_after_s=1.5)  # > 0.2 s + 1 s
    clock = _clock(clock_session, swarm, tick_timeout_s=5.0)
    try:
        stats = clock.run()
        returned = time.monotonic()
    finally:
        clock.close()
        agent.join(5.0)
    assert stats.ticks_published == TICKS + 1
    assert "final" in answered and answered["final"] <= returned  # waited for the answer
    assert stats.deadline_misses == 1  # the final tick, late by far more than a period


def test_realtime_clock_gives_up_on_a_silent_final_tick(sessions: tuple[Any, Any, str]) -> None:
    clock_session, agent_session, swarm = sessions
    _, agent = _participant(agent_session, swarm, final_after_s=None)
    clock = _clock(clock_session, swarm, tick_timeout_s=0.5)
    try:
        started = time.monotonic()
        stats = clock.run()
        took = time.monotonic() - started
    finally:
        clock.close()
        agent.join(5.0)
    assert stats.ticks_published == TICKS + 1
    assert stats.deadline_misses == 1  # counted once: late, then not waited for any longer
    assert took >= 0.6 + 0.2 + 0.5  # to the final tick, a period late, then the tick timeout
