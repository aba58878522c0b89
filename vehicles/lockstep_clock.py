"""The vehicle loop's clock in a lockstep swarm, over :mod:`uavlink.bus.lockstep`.

The protocol: docs/swarm.md, "One lockstep tick".

``time_until(t_{k+1})`` answers "not yet" until the swarm clock has granted tick k and,
while the vehicle is in OFFBOARD, until the agent's setpoint for t_k (SET_ATTITUDE_TARGET
with ``time_boot_ms`` = t_k) has arrived — so the vehicle advances from t_k with the
setpoint computed from its own t_k telemetry. By default (``setpoint_wait_s`` infinite)
it waits as long as its agent lives: a stalled agent delays the run, it does not change it.
With a finite ``setpoint_wait_s`` (an external agent's vehicle) it advances past that
much wall time with the last setpoint (a counted deadline miss, which the clock reports
as a fault); after three misses in a row it stops waiting until its agent speaks again.
It does not wait at all once its agent's liveliness token is gone (a dead agent must not
slow the swarm; the vehicle's own failsafe then falls back to CRUISE). With
``setpoint_wait_s = 0`` (a real-time swarm) it never waits: the real MAVLink latency adds
to the emulated delays.
``tick_done`` reports the tick.

:class:`MavlinkTee` puts the vehicle's own MAVLink on the same session: every frame it
sends and every frame its agent sent it, each stamped with the simulation time, the
frames of a tick of all the process's vehicles in one ``records/vehicle/<id>`` sample
(:mod:`uavlink.bus.records`) that the recorder writes on ``vehicle/<id>/mavlink/down``
and ``…/up``, so the log keeps the vehicle (and its CRUISE
fallback) when the agent is gone.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any

from uavlink.bus.keys import vehicle_key
from uavlink.bus.lockstep import Member, Participant
from uavlink.bus.messages import State, encode
from uavlink.bus.records import DOWN, UP, Records
from uavlink.bus.session import declare_publisher, sim_time_attachment
from uavlink.mavlink.client import COMPANION_COMPONENT
from uavlink.mavlink.wire import frame_source

__all__ = ["LockstepVehicleClock", "MavlinkTee", "StatePublisher"]

_log = logging.getLogger("uavlink.vehicle")
_POLL_S = 0.5  # the tick callback wakes the loop; this only bounds a lost wake-up


class LockstepVehicleClock:
    def __init__(
        self,
        participant: Participant | Member,
        period_ms: int,
        *,
        setpoint_wait_s: float = math.inf,
        agent_gone: Callable[[], bool] = lambda: False,
    ) -> None:
        self.participant = participant
        self._agent_gone = agent_gone  # its agent's liveliness token went away
        self.period_ms = period_ms
        self.setpoint_wait_s = setpoint_wait_s
        self._t = 0.0
        self._granted = -1
        self._granted_at = 0.0
        self._final_tick: int | None = None  # the run's last tick, once granted
        self._setpoint_ready: Callable[[int], bool] = lambda _ms: True
        self.deadline_misses = 0
        self._consecutive_misses = 0
        self.final_done = False
        self.overruns = 0

    def bind(self, setpoint_ready: Callable[[int], bool]) -> None:
        """``setpoint_ready(t_ms)``: may the vehicle leave t_ms. (The process wakes its I/O
        wait on a tick: the participant's ``on_tick``.)"""
        self._setpoint_ready = setpoint_ready

    def now(self) -> float:
        return self._t

    @property
    def granted(self) -> int:
        """The newest tick the swarm clock has granted (−1: none yet)."""
        return self._granted

    def _tick_of(self, t_next: float) -> int:
        return round(t_next * 1000.0 / self.period_ms) - 1

    def time_until(self, t: float) -> float:
        k = self._tick_of(t)
        while self._granted < k:
            tick = self.participant.next_tick(timeout_s=0.0)
            if tick is None:
                return _POLL_S
            self._granted = tick.tick
            self._granted_at = time.monotonic()
            if tick.final:
                self._final_tick = tick.tick
        t_ms = k * self.period_ms
        if self.setpoint_wait_s <= 0:  # a real-time swarm: fly whatever setpoint has arrived
            return 0.0
        if k == self._final_tick:  # agents command nothing on the final tick: none will come
            return 0.0
        if self._setpoint_ready(t_ms):
            self._consecutive_misses = 0
            return 0.0
        if self._agent_gone() or self._consecutive_misses >= 3:
            return 0.0  # the agent is gone; fly on (the setpoint failsafe will act)
        waited = time.monotonic() - self._granted_at
        if waited < self.setpoint_wait_s:
            return min(_POLL_S, self.setpoint_wait_s - waited)
        self.deadline_misses += 1
        self._consecutive_misses += 1
        _log.warning(
            "lockstep: no setpoint for t = %.3f s within %.1f s; flying the last one",
            t_ms / 1000,
            self.setpoint_wait_s,
        )
        return 0.0

    def tick_done(self, t: float) -> None:
        self._t = t
        self.participant.done(self._tick_of(t), self.deadline_misses)


def _float32(x: float) -> float:
    """``x`` as a MAVLink ``float`` field carries it (what the agent reads back)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


class StatePublisher:
    """The Zenoh side of a vehicle that no uavlink agent flies (``--publish-state``; the
    software of ``uavlink run --external-agent`` flies it over MAVLink): its ``state`` each
    tick, as its agent would publish it — the tick's LOCAL_POSITION_NED values, so float32
    — and its agent's liveliness token, so that the other agents wait for its samples, and
    see it gone, as they do for an agent's."""

    def __init__(self, session: Any, swarm: str, sysid: int) -> None:
        from uavlink.bus.keys import key

        self.sysid = sysid
        self.published = -1  # the last tick published
        self._pub = declare_publisher(session, vehicle_key(swarm, sysid, "state"))
        self._token = session.liveliness().declare_token(key(swarm, f"alive/agent/{sysid}"))

    def publish(self, tick: int, t: float, p: Sequence[float], v_ned: Sequence[float]) -> None:
        state = State(
            sysid=self.sysid,
            seq=tick,
            t=t,
            p=[_float32(float(x)) for x in p],
            v=[_float32(float(v_ned[0])), _float32(float(v_ned[1])), -_float32(float(v_ned[2]))],
        )
        try:
            self._pub.put(encode(state), attachment=sim_time_attachment(t))
        except Exception:  # the session is closing: the flight goes on
            _log.debug("state put failed", exc_info=True)
        self.published = tick


class MavlinkTee:
    """A vehicle's MAVLink onto Zenoh, for the log: frames sent (``mavlink/down``) and its
    agent's frames received (``mavlink/up``; frames of anyone else reach the vehicle through
    the agent from a bridge that published them on ``mavlink/up`` already).

    Frames are kept in its process's :class:`~uavlink.bus.records.Records`, which the
    vehicles of a process share: :meth:`flush` puts what all of them kept in one sample on
    ``records/vehicle/<id>``. The vehicle flushes once per tick flown (the first vehicle of
    a tick to flush puts every flown vehicle's frames; the others find nothing left), and at
    once while its clock holds it."""

    def __init__(self, records: Records, sysid: int) -> None:
        self.sysid = sysid
        self.agent = (sysid, COMPANION_COMPONENT)
        self.records = records

    def sent(self, frames: Sequence[bytes], t: float) -> None:
        if frames:
            t_ns, sysid = round(t * 1e9), self.sysid
            self.records.extend([(sysid, DOWN, t_ns, frame) for frame in frames])

    def received(self, datagram: bytes, t: float) -> None:
        """A datagram the endpoint took: teed if it is its agent's frame."""
        if frame_source(datagram) == self.agent:
            self.records.add(self.sysid, UP, round(t * 1e9), datagram)

    def flush(self) -> None:
        self.records.flush()
