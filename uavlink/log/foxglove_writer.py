"""Foxglove frames of a swarm written into a log as it is recorded (docs/foxglove.md).

:class:`FoxgloveWriter` is fed what a log records (states, controls, obstacles, formation
commands, in time order) and writes decimated, whole frames of
:mod:`uavlink.log.foxglove`'s messages: transforms at the frame rate, the whole scene and
the vehicles' fixes every :data:`SCENE_EVERY` frames.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from uavlink.bus.messages import State
from uavlink.log.foxglove import (
    FRAME_TRANSFORMS,
    HOME,
    LOCATION_FIX,
    SCENE_UPDATE,
    Home,
    Vec3,
    VehicleSample,
    enu,
    fix_topic,
    frame_transforms,
    location_fix,
    obstacle_entity,
    scene_topic,
    schema_data,
    slot_entity,
    tf_topic,
    timestamp,
    trail_entity,
    vehicle_entity,
)
from uavlink.log.writer import LogWriter

__all__ = ["SCENE_EVERY", "FoxgloveWriter"]

_json = msgspec.json.Encoder()  # NaN/inf become null; never raises on floats
_state_decoder = msgspec.json.Decoder(State)
_SIZE_M = 20.0  # vehicle arrows and slot markers in the log writers' scenes
SCENE_EVERY = 5  # scene updates at a fifth of the frame rate (2 Hz at the default 10 Hz)


@dataclass(frozen=True, slots=True)
class _Formation:
    t_start: float
    p0: tuple[float, float, float]
    v0: tuple[float, float, float]
    offsets: dict[int, tuple[float, float, float]]


def _vec(v: Sequence[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


class _Trail:
    """The last ``length`` trail points of one vehicle, kept with their JSON encoding."""

    def __init__(self, length: int) -> None:
        self.points: deque[tuple[float, float, float]] = deque(maxlen=length)
        self._encoded: deque[bytes] = deque(maxlen=length)

    def append(self, p: tuple[float, float, float]) -> None:
        self.points.append(p)
        self._encoded.append(_json.encode(enu(p)))

    def encoded(self, current: tuple[float, float, float]) -> msgspec.Raw | None:
        """The JSON array of the ENU points plus ``current`` (if it is not the last one);
        None below two points."""
        parts = list(self._encoded)
        if self.points and self.points[-1] != current:
            parts.append(_json.encode(enu(current)))
        if len(parts) < 2:
            return None
        return msgspec.Raw(b"[" + b",".join(parts) + b"]")


def _untimed(entity: dict[str, Any]) -> bytes:
    """An entity's JSON without its ``timestamp`` (its first key), for :func:`_stamped`."""
    return _json.encode({k: v for k, v in entity.items() if k != "timestamp"})


def _stamped(ts_json: bytes, untimed: bytes) -> bytes:
    """The entity's JSON with ``timestamp`` first, as :func:`_entity` orders it."""
    return b'{"timestamp":' + ts_json + b"," + untimed[1:]


class FoxgloveWriter:
    """Decimated Foxglove frames of one swarm, written into a :class:`LogWriter`.

    Feed it what the log records: :meth:`state` per vehicle sample (in time order, as a
    lockstep swarm or the batch engine produces them), :meth:`control` (bank),
    :meth:`obstacles`, :meth:`formation`; call :meth:`finish` before closing the log.
    A frame for time ``T`` (the newest sample time, on or after a ``1/rate_hz`` grid
    point) is written when the first later sample arrives, from the newest sample of
    every vehicle; :meth:`finish` writes the last state. Trails keep one point per
    ``trail_interval_s`` (the last ``trail_length``) plus the current position.
    """

    def __init__(
        self,
        log: LogWriter,
        swarm: str,
        *,
        rate_hz: float = 10.0,
        trail_interval_s: float = 1.0,
        trail_length: int = 60,
        home: Home = HOME,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.log, self.swarm, self.rate_hz, self.home = log, swarm, rate_hz, home
        self.frames = 0
        self._latest: dict[int, tuple[float, Vec3, Vec3]] = {}  # sysid → (t, p, v)
        self._pending: dict[int, tuple[float, bytes]] = {}  # sysid → (t, state JSON)
        self._phi: dict[int, float] = {}
        self._trails: dict[int, _Trail] = {}
        self._trail_length = trail_length
        self._trail_interval_s = trail_interval_s
        self._trail_due = 0.0
        self._obstacles: list[tuple[Vec3, float]] = []
        self._formations: list[_Formation] = []
        self._frame_t: float | None = None  # newest sample time
        self._next_grid = 0.0
        self._written_t: float | None = None
        self._channels: dict[str, int] = {}
        self._fix_topics: dict[int, str] = {}
        self._static: list[bytes] = []  # untimed JSON of the vehicle and obstacle entities
        self._static_key: tuple[int, ...] | None = None  # the vehicles they were made for

    # inputs ----------------------------------------------------------------------------
    def obstacles(self, spheres: Sequence[tuple[Vec3, float]]) -> None:
        self._obstacles = [(_vec(c), float(r)) for c, r in spheres]
        self._static_key = None  # the scene's cached entities include the obstacles

    def formation(self, t_start: float, p0: Vec3, v0: Vec3, offsets: Mapping[int, Vec3]) -> None:
        """A commanded formation: slots ``p0 + v0 (t − t_start) + d_i`` from ``t_start``."""
        item = _Formation(
            float(t_start), _vec(p0), _vec(v0), {int(i): _vec(d) for i, d in offsets.items()}
        )
        self._formations.append(item)
        self._formations.sort(key=lambda f: f.t_start)

    def control(self, sysid: int, phi: float) -> None:
        self._phi[sysid] = float(phi)

    def state(self, sysid: int, t: float, p: Vec3, v: Vec3) -> None:
        self._advance(t)
        self._latest[sysid] = (t, p, v)
        self._pending.pop(sysid, None)

    def states(
        self, t: float, sysids: Sequence[int], ps: Sequence[Vec3], vs: Sequence[Vec3]
    ) -> None:
        """:meth:`state` of several vehicles at one time ``t``."""
        self._advance(t)
        latest, pending = self._latest, self._pending
        for sysid, p, v in zip(sysids, ps, vs, strict=True):
            latest[sysid] = (t, p, v)
            pending.pop(sysid, None)

    def state_payload(self, sysid: int, t: float, payload: bytes) -> None:
        """:meth:`state` from the JSON of a ``state`` message, decoded only if a frame
        uses it: the recorder calls this for every sample, and most are superseded by the
        vehicle's next one before a frame is written. A payload that does not decode to a
        state leaves the vehicle's previous sample in the frames."""
        self._advance(t)
        self._pending[sysid] = (t, payload)

    def _advance(self, t: float) -> None:
        # Runs for every state sample: the frame of the samples so far is written when
        # the first later one arrives; VehicleSamples are built only then.
        frame_t = self._frame_t
        if frame_t is None:
            self._frame_t = t
        elif t > frame_t:
            if t > frame_t + 1e-9:
                self._maybe_write()
            self._frame_t = t

    def _decode_pending(self) -> None:
        for sysid, (t, payload) in self._pending.items():
            try:
                s = _state_decoder.decode(payload)
            except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
                continue  # (a peer's payload nested too deeply: msgspec's RecursionError)
            if len(s.p) == 3 and len(s.v) == 3:
                self._latest[sysid] = (t, s.p, s.v)
        self._pending.clear()

    def finish(self) -> None:
        """Write the frame of the newest samples if it was not written yet."""
        if self._frame_t is not None and self._written_t != self._frame_t:
            self._write(self._frame_t)

    # output ----------------------------------------------------------------------------
    def _maybe_write(self) -> None:
        assert self._frame_t is not None
        if self._frame_t + 1e-9 >= self._next_grid:
            self._write(self._frame_t)
            self._next_grid = (math.floor(self._frame_t * self.rate_hz + 1e-6) + 1) / self.rate_hz

    def _slots(self, t: float) -> dict[int, tuple[float, float, float]]:
        active = [f for f in self._formations if f.t_start <= t + 1e-9]
        if not active:
            return {}
        f = active[-1]
        dt = t - f.t_start
        ref = [f.p0[k] + f.v0[k] * dt for k in range(3)]
        return {i: (ref[0] + d[0], ref[1] + d[1], ref[2] + d[2]) for i, d in f.offsets.items()}

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self.log.schema(schema, "jsonschema", schema_data(schema))
            cid = self.log.register_channel(topic, "json", sid)
            self._channels[topic] = cid
        return cid

    def _fix_topic(self, sysid: int) -> str:
        topic = self._fix_topics.get(sysid)
        if topic is None:
            topic = self._fix_topics[sysid] = fix_topic(self.swarm, sysid)
        return topic

    def _put(self, topic: str, schema: str, log_time_ns: int, message: dict[str, Any]) -> None:
        self._put_bytes(topic, schema, log_time_ns, _json.encode(message))

    def _put_bytes(self, topic: str, schema: str, log_time_ns: int, data: bytes) -> None:
        self.log.write_message(self._channel(topic, schema), log_time_ns, log_time_ns, data)

    def _scene(self, t: float, vehicles: Sequence[VehicleSample], log_time_ns: int) -> bytes:
        """:func:`scene_update`'s JSON for this frame. The vehicle and obstacle entities
        only change with the set of vehicles or obstacles: their JSON is kept, and only
        the timestamp is spliced in."""
        ts = timestamp(log_time_ns)
        key = tuple(s.sysid for s in vehicles)
        if self._static_key != key:
            untimed = [vehicle_entity(ts, i, _SIZE_M) for i in key]
            untimed += [
                obstacle_entity(ts, n, c, r) for n, (c, r) in enumerate(self._obstacles, start=1)
            ]
            self._static, self._static_key = [_untimed(e) for e in untimed], key
        ts_json = _json.encode(ts)
        parts = [_stamped(ts_json, u) for u in self._static]
        slots = self._slots(t)
        parts += [_json.encode(slot_entity(ts, i, slots[i], _SIZE_M)) for i in sorted(slots)]
        for s in vehicles:
            raw = self._trails[s.sysid].encoded(s.p)
            if raw is not None:
                parts.append(_json.encode(trail_entity(ts, s.sysid, raw)))
        return b'{"deletions":[],"entities":[' + b",".join(parts) + b"]}"

    def _write(self, t: float) -> None:
        if self._pending:
            self._decode_pending()
        phis = self._phi
        vehicles = [
            VehicleSample(sysid, float(ts), _vec(p), _vec(v), phis.get(sysid))
            for sysid, (ts, p, v) in sorted(self._latest.items())
        ]
        sample_trail = t + 1e-9 >= self._trail_due
        if sample_trail:
            self._trail_due = t + self._trail_interval_s
        for s in vehicles:
            trail = self._trails.get(s.sysid)
            if trail is None:
                trail = self._trails[s.sysid] = _Trail(self._trail_length)
            if sample_trail:
                trail.append(s.p)
        log_time_ns = self.log.epoch_ns + round(t * 1e9)
        self._put(
            tf_topic(self.swarm),
            FRAME_TRANSFORMS,
            log_time_ns,
            frame_transforms(vehicles, log_time_ns),
        )
        # The scene (obstacles, slots, trails; vehicles are frame-locked to their tf frames,
        # so they move at the full rate) is redrawn every SCENE_EVERY frames: it is the
        # costly message, and world-fixed things change slowly.
        if self.frames % SCENE_EVERY == 0:
            self._put_bytes(
                scene_topic(self.swarm),
                SCENE_UPDATE,
                log_time_ns,
                self._scene(t, vehicles, log_time_ns),
            )
            # Fixes at the scene's rate too (2 Hz, a GNSS receiver's): the map needs no more,
            # and twelve messages a frame were a third of a frame's cost.
            ts = timestamp(log_time_ns)
            for s in vehicles:
                fix = location_fix(s, log_time_ns, self.home, ts)
                self._put(self._fix_topic(s.sysid), LOCATION_FIX, log_time_ns, fix)
        self._written_t = t
        self.frames += 1
