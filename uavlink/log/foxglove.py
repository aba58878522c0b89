"""Foxglove channels of a log (docs/foxglove.md) and decoded per-message MAVLink JSON channels.

Pure builders turn vehicle states (model frame: x north, y east, z up,
docs/reference/conventions.md) into Foxglove's own message types, in ENU (x east, y north,
z up) with timestamps ``{sec, nsec}`` taken from the log time:

- ``foxglove.FrameTransforms`` on ``uavlink/<swarm>/foxglove/tf``: ``world`` → ``uav<id>``
  per vehicle (ENU translation; body attitude from heading χ, flight-path angle γ and,
  when a ``control`` sample gave it, bank φ; body axes x forward, y left, z up);
- ``foxglove.SceneUpdate`` on ``uavlink/<swarm>/foxglove/scene``: vehicles (entity
  ``uav<id>``, a heading arrow and a label, locked to their frame), obstacles as spheres
  (``obstacle/<n>``), formation slots ``p_0(t) + d_i`` (``slot/uav<id>``) and trails
  (``trail/uav<id>``, a line strip of the last positions);
- ``foxglove.LocationFix`` on ``uavlink/<swarm>/vehicle/<id>/fix``: latitude, longitude,
  altitude from the vehicle's home (its ``HOME_*`` parameter defaults), flat earth as the
  vehicle's GLOBAL_POSITION_INT.

The schemas are Foxglove's published JSON Schemas, shipped verbatim in
``uavlink/data/foxglove`` (see its README). :class:`FoxgloveWriter` decimates (10 Hz by
default) and writes whole frames: every SceneUpdate holds the whole scene, so a seek in
Foxglove shows everything. :class:`MavlinkJsonWriter` writes each raw MAVLink frame of a
``mavlink/down|up`` channel again as JSON on ``.../mavlink/<dir>/<MESSAGE>``, with a
JSON Schema generated from the pymavlink dialect.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any

import msgspec

from uavlink.bus.keys import key, parse_key, vehicle_key
from uavlink.bus.messages import State
from uavlink.core import frames
from uavlink.core.geodesy import DEFAULT_HOME, Home
from uavlink.core.geodesy import location as geodetic_location
from uavlink.log import LogWriter

__all__ = [
    "FRAME_TRANSFORMS",
    "HOME",
    "LOCATION_FIX",
    "MAVLINK_SCHEMA_PREFIX",
    "SCENE_UPDATE",
    "WORLD_FRAME",
    "FoxgloveWriter",
    "Home",
    "MavlinkJsonWriter",
    "VehicleSample",
    "attitude_enu",
    "fix_topic",
    "frame_transforms",
    "heading_and_flight_path",
    "is_derived_topic",
    "location",
    "location_fix",
    "mavlink_json_schema",
    "scene_topic",
    "scene_update",
    "schema_data",
    "tf_topic",
    "timestamp",
    "vehicle_frame",
]

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
LOCATION_FIX = "foxglove.LocationFix"
_SCHEMA_FILES = {
    FRAME_TRANSFORMS: "FrameTransforms.json",
    SCENE_UPDATE: "SceneUpdate.json",
    LOCATION_FIX: "LocationFix.json",
}
MAVLINK_SCHEMA_PREFIX = "uavlink.mavlink."
WORLD_FRAME = "world"
Vec3 = Sequence[float]


HOME = DEFAULT_HOME  # the vehicle's HOME_LAT_DEG / HOME_LON_DEG / HOME_ALT_M defaults


@cache
def schema_data(name: str) -> bytes:
    """The shipped, verbatim JSON Schema of a Foxglove schema name (``foxglove.X``)."""
    file = _SCHEMA_FILES[name]
    return resources.files("uavlink").joinpath("data", "foxglove", file).read_bytes()


def tf_topic(swarm: str) -> str:
    return key(swarm, "foxglove/tf")


def scene_topic(swarm: str) -> str:
    return key(swarm, "foxglove/scene")


def fix_topic(swarm: str, sysid: int) -> str:
    return vehicle_key(swarm, sysid, "fix")


@cache
def vehicle_frame(sysid: int) -> str:
    return f"uav{sysid}"


def is_derived_topic(topic: str) -> bool:
    """Topics the log writers derive themselves (Foxglove, fixes, decoded MAVLink)."""
    parsed = parse_key(topic)
    if parsed is None:
        return False
    kind = parsed.kind
    if parsed.sysid is None:
        return kind in ("foxglove/tf", "foxglove/scene")
    return kind == "fix" or kind.startswith(("mavlink/down/", "mavlink/up/"))


# -- pure builders ----------------------------------------------------------------------


def timestamp(log_time_ns: int) -> dict[str, int]:
    """Foxglove ``time`` of a log time (ns)."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def heading_and_flight_path(v: Vec3) -> tuple[float, float]:
    """χ (from north, positive east) and γ (positive up) of a model-frame velocity."""
    vx, vy, vz = (float(c) for c in v)
    return math.atan2(vy, vx), math.atan2(vz, math.hypot(vx, vy))


# ENU ← NED: swap x/y, flip z (a rotation of π about (1, 1, 0)/√2); FRD ← FLU: π about x.
_SIZE_M = 20.0  # vehicle arrows and slot markers in the log writers' scenes
SCENE_EVERY = 5  # scene updates at a fifth of the frame rate (2 Hz at the default 10 Hz)
_SQRT_HALF = math.sqrt(0.5)


def attitude_enu(chi: float, gamma: float, phi: float = 0.0) -> tuple[float, float, float, float]:
    """Body (x forward, y left, z up) → ENU attitude as Foxglove's ``(x, y, z, w)``.

    The aircraft's attitude in NED is yaw χ, pitch γ, roll φ (the wind axes,
    docs/reference/conventions.md); this re-expresses it between the ENU world and a
    forward-left-up body frame. Scalar quaternion maths (:mod:`uavlink.core.frames`): it runs for
    every vehicle of every frame.
    """
    w, x, y, z = frames.wind_quaternion(chi, gamma, phi)
    # q_ENU_NED ⊗ q ⊗ q_FRD_FLU with q_ENU_NED = (0, s, s, 0), s = √½, and q_FRD_FLU =
    # (0, 1, 0, 0), multiplied out (this runs for every vehicle of every frame).
    s = _SQRT_HALF
    w, x, y, z = -s * (w + z), -s * (x + y), s * (y - x), s * (z - w)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return x, y, z, w


def _enu(p: Vec3) -> dict[str, float]:
    return {"x": float(p[1]), "y": float(p[0]), "z": float(p[2])}


def location(p: Vec3, home: Home = HOME) -> tuple[float, float, float]:
    """(lat°, lon°, alt m) of a model-frame position: the vehicle's flat-earth formula."""
    return geodetic_location(home, p)


@dataclass(frozen=True, slots=True)
class VehicleSample:
    """One vehicle at one time: model-frame ``p``, ``v``; ``phi`` the bank if known.

    ``chi`` and ``gamma`` (heading and flight path of ``v``) are computed once, here."""

    sysid: int
    t: float
    p: tuple[float, float, float]
    v: tuple[float, float, float]
    phi: float | None = None
    chi: float = field(init=False)
    gamma: float = field(init=False)

    def __post_init__(self) -> None:
        chi, gamma = heading_and_flight_path(self.v)
        object.__setattr__(self, "chi", chi)
        object.__setattr__(self, "gamma", gamma)

    def rotation(self) -> dict[str, float]:
        x, y, z, w = attitude_enu(self.chi, self.gamma, self.phi or 0.0)
        return {"x": x, "y": y, "z": z, "w": w}


_PALETTE = (
    (0.12, 0.47, 0.71),
    (1.00, 0.50, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.50, 0.50, 0.50),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)


@cache
def _color(sysid: int, alpha: float = 1.0) -> dict[str, float]:
    # Cached: the same (never mutated) dict goes into every message that uses it.
    r, g, b = _PALETTE[(sysid - 1) % len(_PALETTE)]
    return {"r": r, "g": g, "b": b, "a": alpha}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"x": 0.0, "y": 0.0, "z": 0.0}


def frame_transforms(vehicles: Sequence[VehicleSample], log_time_ns: int) -> dict[str, Any]:
    """``foxglove.FrameTransforms``: ``world`` → ``uav<id>`` for each vehicle."""
    ts = timestamp(log_time_ns)
    return {
        "transforms": [
            {
                "timestamp": ts,
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": vehicle_frame(s.sysid),
                "translation": _enu(s.p),
                "rotation": s.rotation(),
            }
            for s in vehicles
        ]
    }


_NO_COVARIANCE = (0.0,) * 9


def location_fix(
    s: VehicleSample, log_time_ns: int, home: Home = HOME, ts: dict[str, int] | None = None
) -> dict[str, Any]:
    """``foxglove.LocationFix`` of one vehicle (no covariance: type UNKNOWN); ``ts`` is
    ``timestamp(log_time_ns)`` if the caller has it."""
    lat, lon, alt = location(s.p, home)
    return {
        "timestamp": ts or timestamp(log_time_ns),
        "frame_id": vehicle_frame(s.sysid),
        "latitude": lat,
        "longitude": lon,
        "altitude": alt,
        "position_covariance": _NO_COVARIANCE,
        "position_covariance_type": 0,
        "heading": s.chi % (2.0 * math.pi),
        "velocity": _enu(s.v),
        "color": _color(s.sysid),
    }


def _entity(ts: dict[str, int], frame_id: str, entity_id: str, **prims: Any) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": ts,
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame_id != WORLD_FRAME,
        "metadata": [],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        entity[name] = prims.get(name, [])
    entity["models"] = []
    return entity


def _pose(position: dict[str, float]) -> dict[str, Any]:
    return {"position": position, "orientation": dict(_IDENTITY)}


def _vehicle_entity(ts: dict[str, int], sysid: int, size_m: float) -> dict[str, Any]:
    """The vehicle's arrow and label, locked to its frame ``uav<id>``."""
    frame = vehicle_frame(sysid)
    arrow = {
        "pose": _pose(dict(_ORIGIN)),
        "shaft_length": size_m,
        "shaft_diameter": 0.15 * size_m,
        "head_length": 0.4 * size_m,
        "head_diameter": 0.35 * size_m,
        "color": _color(sysid),
    }
    label = {
        "pose": _pose({"x": 0.0, "y": 0.0, "z": 0.75 * size_m}),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
        "text": frame,
    }
    return _entity(ts, frame, frame, arrows=[arrow], texts=[label])


def _obstacle_entity(ts: dict[str, int], n: int, centre: Vec3, radius: float) -> dict[str, Any]:
    d = 2.0 * float(radius)
    sphere = {
        "pose": _pose(_enu(centre)),
        "size": {"x": d, "y": d, "z": d},
        "color": {"r": 0.85, "g": 0.1, "b": 0.1, "a": 0.35},
    }
    return _entity(ts, WORLD_FRAME, f"obstacle/{n}", spheres=[sphere])


def _slot_entity(ts: dict[str, int], sysid: int, slot: Vec3, size_m: float) -> dict[str, Any]:
    marker = {
        "pose": _pose(_enu(slot)),
        "size": {"x": 0.5 * size_m, "y": 0.5 * size_m, "z": 0.5 * size_m},
        "color": _color(sysid, 0.3),
    }
    return _entity(ts, WORLD_FRAME, f"slot/{vehicle_frame(sysid)}", cubes=[marker])


def _trail_entity(ts: dict[str, int], sysid: int, points: Any) -> dict[str, Any]:
    line = {
        "type": 0,  # LINE_STRIP
        "pose": _pose(dict(_ORIGIN)),
        "thickness": 2.0,
        "scale_invariant": True,
        "points": points,
        "color": _color(sysid, 0.8),
        "colors": [],
        "indices": [],
    }
    return _entity(ts, WORLD_FRAME, f"trail/{vehicle_frame(sysid)}", lines=[line])


def _untimed(entity: dict[str, Any]) -> bytes:
    """An entity's JSON without its ``timestamp`` (its first key), for :func:`_stamped`."""
    return _json.encode({k: v for k, v in entity.items() if k != "timestamp"})


def _stamped(ts_json: bytes, untimed: bytes) -> bytes:
    """The entity's JSON with ``timestamp`` first, as :func:`_entity` orders it."""
    return b'{"timestamp":' + ts_json + b"," + untimed[1:]


def scene_update(
    vehicles: Sequence[VehicleSample],
    log_time_ns: int,
    *,
    obstacles: Sequence[tuple[Vec3, float]] = (),
    slots: Mapping[int, Vec3] | None = None,
    trails: Mapping[int, Sequence[Vec3]] | None = None,
    encoded_trails: Mapping[int, msgspec.Raw] | None = None,
    size_m: float = 20.0,
) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` of the whole scene (model-frame inputs, ENU output).

    ``trails`` are model-frame points per vehicle; ``encoded_trails`` the same already
    encoded as a JSON array of ENU points of at least two (what :class:`FoxgloveWriter`
    keeps, so that a scene does not re-encode every trail point). ``size_m`` scales the
    vehicle arrows and slot markers.
    """
    ts = timestamp(log_time_ns)
    entities = [_vehicle_entity(ts, s.sysid, size_m) for s in vehicles]
    entities += [_obstacle_entity(ts, n, c, r) for n, (c, r) in enumerate(obstacles, start=1)]
    entities += [_slot_entity(ts, i, slot, size_m) for i, slot in sorted((slots or {}).items())]
    lines: dict[int, Any] = {i: [_enu(p) for p in pts] for i, pts in (trails or {}).items()}
    lines.update(encoded_trails or {})
    for sysid, points in sorted(lines.items()):
        if isinstance(points, msgspec.Raw) or len(points) >= 2:
            entities.append(_trail_entity(ts, sysid, points))
    return {"deletions": [], "entities": entities}


# -- writing into a log -----------------------------------------------------------------

_json = msgspec.json.Encoder()  # NaN/inf become null; never raises on floats
_state_decoder = msgspec.json.Decoder(State)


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
        self._encoded.append(_json.encode(_enu(p)))

    def encoded(self, current: tuple[float, float, float]) -> msgspec.Raw | None:
        """The JSON array of the ENU points plus ``current`` (if it is not the last one);
        None below two points."""
        parts = list(self._encoded)
        if self.points and self.points[-1] != current:
            parts.append(_json.encode(_enu(current)))
        if len(parts) < 2:
            return None
        return msgspec.Raw(b"[" + b",".join(parts) + b"]")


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
            untimed = [_vehicle_entity(ts, i, _SIZE_M) for i in key]
            untimed += [
                _obstacle_entity(ts, n, c, r) for n, (c, r) in enumerate(self._obstacles, start=1)
            ]
            self._static, self._static_key = [_untimed(e) for e in untimed], key
        ts_json = _json.encode(ts)
        parts = [_stamped(ts_json, u) for u in self._static]
        slots = self._slots(t)
        parts += [_json.encode(_slot_entity(ts, i, slots[i], _SIZE_M)) for i in sorted(slots)]
        for s in vehicles:
            raw = self._trails[s.sysid].encoded(s.p)
            if raw is not None:
                parts.append(_json.encode(_trail_entity(ts, s.sysid, raw)))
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


# -- decoded MAVLink ----------------------------------------------------------------------

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def _field_schema(ftype: str) -> dict[str, Any]:
    if ftype in ("float", "double"):
        return {"type": ["number", "null"]}  # NaN (MAVLink's "unknown") is written as null
    if ftype == "char":
        return {"type": "string"}
    low, high = _INT_RANGES[ftype]
    return {"type": "integer", "minimum": low, "maximum": high}


def mavlink_json_schema(message_type: Any) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of ``msg.to_dict()`` for a pymavlink message class."""
    name = message_type.msgname
    units = getattr(message_type, "fieldunits_by_name", {}) or {}
    enums = getattr(message_type, "fieldenums_by_name", {}) or {}
    props: dict[str, Any] = {"mavpackettype": {"type": "string", "const": name}}
    # fieldtypes follow fieldnames (declaration order), array_lengths the wire order.
    lengths = dict(zip(message_type.ordered_fieldnames, message_type.array_lengths, strict=True))
    for fname, ftype in zip(message_type.fieldnames, message_type.fieldtypes, strict=True):
        length = lengths[fname]
        item = _field_schema(ftype)
        if length and ftype != "char":
            prop: dict[str, Any] = {
                "type": "array",
                "items": item,
                "minItems": length,
                "maxItems": length,
            }
        else:
            prop = item
        notes = [f"MAVLink {ftype}" + (f"[{length}]" if length else "")]
        if fname in units:
            notes.append(f"unit {units[fname]}")
        if fname in enums:
            notes.append(f"enum {enums[fname]}")
        prop["description"] = ", ".join(notes)
        props[fname] = prop
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"{MAVLINK_SCHEMA_PREFIX}{name}",
        "description": f"MAVLink message {name} (id {message_type.id}) as pymavlink's to_dict()",
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


_MAVLINK_SCHEMAS: dict[str, bytes] = {}


def _mavlink_schema_bytes(message_type: Any) -> bytes:
    name = str(message_type.msgname)
    data = _MAVLINK_SCHEMAS.get(name)
    if data is None:
        data = _MAVLINK_SCHEMAS[name] = msgspec.json.encode(mavlink_json_schema(message_type))
    return data


class MavlinkJsonWriter:
    """Decodes raw MAVLink 2 frames and writes each on ``<raw topic>/<MESSAGE>`` as JSON."""

    def __init__(self, log: LogWriter) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.log = log
        self._codec = mavlink.MAVLink(None)
        self._channels: dict[tuple[str, str], int] = {}
        self.undecodable = 0

    def frame(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> str | None:
        """Write one frame's decoded message; its type name, or None if it does not decode."""
        try:
            msg = self._codec.decode(bytearray(data))
        except Exception:  # a damaged or unknown frame: the raw channel still has it
            self.undecodable += 1
            return None
        name = msg.get_type()
        cid = self._channels.get((topic, name))
        if cid is None:
            schema = self.log.schema(
                f"{MAVLINK_SCHEMA_PREFIX}{name}", "jsonschema", _mavlink_schema_bytes(type(msg))
            )
            cid = self.log.register_channel(f"{topic}/{name}", "json", schema)
            self._channels[(topic, name)] = cid
        self.log.write_message(cid, log_time_ns, publish_time_ns, _json.encode(msg.to_dict()))
        return str(name)
