"""Payload types of the Zenoh keys and MCAP channels, with schema and codec.

The keys, and each type's fields with their units: docs/reference/zenoh-keys.md.

Each payload is a msgspec Struct; :func:`json_schema` gives the JSON Schema that goes into
MCAP (schema name ``uavlink.<Type>``), :func:`encode`/:func:`decode` the UTF-8 JSON wire
form. Encoding is deterministic (shortest round-trip float repr, field order fixed), which
the determinism tests rely on.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, TypeVar

import msgspec
from msgspec import Meta

__all__ = [
    "PAYLOAD_TYPES",
    "Clock",
    "ClockSummary",
    "Control",
    "FormationCommand",
    "GroundEvent",
    "Link",
    "LinkChange",
    "LinkSample",
    "LockstepDone",
    "Obstacles",
    "RunLog",
    "Sphere",
    "State",
    "Status",
    "decode",
    "encode",
    "json_schema",
    "schema_bytes",
    "schema_name",
]

T = TypeVar("T", bound=msgspec.Struct)

# -- constraints checked by decode (a peer's payload is validated at the edge) ----------------
# Bounds are far outside any flight (a billion metres, seconds or m/s) but keep every value
# finite and every time convertible to int64 nanoseconds; JSON has no NaN, and a number that
# overflows a float (1e400) decodes as inf, which the bounds reject. Encoding is unchanged.
LIMIT = 1e9
MAX_VEHICLE_ID = (1 << 20) - 1  # = uavlink.scenario.MAX_VEHICLE_ID (the batch engine's range)
MAX_COUNT = (1 << 53) - 1  # seq, tick, counters: exact in a float, far beyond any run
Finite = Annotated[float, Meta(ge=-LIMIT, le=LIMIT)]
NonNegative = Annotated[float, Meta(ge=0.0, le=LIMIT)]
Time = Annotated[float, Meta(ge=-LIMIT, le=LIMIT)]
SysId = Annotated[int, Meta(ge=1, le=MAX_VEHICLE_ID)]
Count = Annotated[int, Meta(ge=0, le=MAX_COUNT)]
Vec3 = Annotated[list[Finite], Meta(min_length=3, max_length=3)]
ShortText = Annotated[str, Meta(max_length=256)]
Text = Annotated[str, Meta(max_length=4096)]
SysIdKey = Annotated[str, Meta(pattern=r"^[1-9][0-9]{0,6}$")]
Offsets = Annotated[dict[SysIdKey, Vec3], Meta(max_length=MAX_VEHICLE_ID)]


class State(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/state``: the state agents exchange, in the model frame.

    Frames and units: docs/reference/conventions.md.
    """

    sysid: SysId
    seq: Count
    t: Time
    p: Vec3
    v: Vec3


class Control(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/control``: Eq. 11's ``u`` and its parts, the setpoint, saturation.

    ``u`` is what went into the inversion (navigation part limited), ``u_achieved`` what
    the clamped setpoint ``[phi, L, T]`` really gives; ``saturation`` is the
    :class:`uavlink.core.inversion.Saturation` mask and ``saturated`` its flag names.
    """

    sysid: SysId
    seq: Count
    t: Time
    formation_id: Count
    u: Vec3
    u_G: Vec3
    u_O: Vec3
    u_R: Vec3
    u_achieved: Vec3
    phi: Finite
    L: Finite
    T: Finite
    saturation: Count
    saturated: Annotated[list[ShortText], Meta(max_length=64)]


class LinkSample(msgspec.Struct, kw_only=True):
    """One incoming link: the sample used (None before any), delay used, target τ, losses."""

    id: SysId
    sample_t: Time | None
    delay_s: Finite | None
    tau_s: Finite
    lost: Count
    dropped: bool


class Link(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/link``: per neighbour, what the receiver used this tick."""

    sysid: SysId
    seq: Count
    t: Time
    neighbours: Annotated[list[LinkSample], Meta(max_length=MAX_VEHICLE_ID)]


class Status(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/status``: the agent's view (active formation, mode, errors)."""

    sysid: SysId
    seq: Count
    t: Time
    formation_id: Count
    mode: ShortText
    errors: Annotated[list[Text], Meta(max_length=256)] = []
    deadline_misses: Count = 0
    # a peer's input dropped, per kind (docs/swarm.md)
    bad_input: Annotated[dict[ShortText, Count], Meta(max_length=64)] = {}


class FormationCommand(msgspec.Struct, kw_only=True):
    """``ground/formation``: a reconfiguration, effective from ``t_start``.

    ``offsets`` are ``d_i`` in the model frame by sysid (as strings, JSON object keys);
    ``offsets_frame`` the same in the formation frame (forward, right, up); ``p0`` is
    ``p_0(t_start)`` and ``v0`` the constant reference velocity.
    """

    id: Count
    name: ShortText
    t_start: Time
    offsets: Offsets
    offsets_frame: Offsets
    p0: Vec3
    v0: Vec3


class Sphere(msgspec.Struct, kw_only=True):
    c: Vec3
    r: NonNegative


class Obstacles(msgspec.Struct, kw_only=True):
    """``obstacles``: bounding spheres (Section 3.2)."""

    t: Time
    spheres: Annotated[list[Sphere], Meta(max_length=1 << 16)]


class Clock(msgspec.Struct, kw_only=True, omit_defaults=True):
    """``clock``: the lockstep tick and its simulation time; ``final`` marks the run's end;
    ``report`` false: a tick inside a lockstep window, which participants do not report
    done (the window's last tick is reported; docs/swarm.md "Lockstep windows")."""

    tick: Count
    t: Time
    final: bool = False
    report: bool = True


class LockstepDone(msgspec.Struct, kw_only=True):
    """``lockstep/<role>/<id>``: a participant finished ``tick``; its deadline misses so far."""

    role: Annotated[str, Meta(pattern=r"^[a-z][a-z0-9_-]{0,31}$")]
    id: Count
    tick: Count
    deadline_misses: Count = 0


class ClockSummary(msgspec.Struct, kw_only=True):
    """``clock/stats``: the clock's statistics at the end of a run (``ClockStats``), which the
    recorder writes to the log's ``uavlink.clock`` metadata."""

    ticks_published: Count
    deadline_misses: Count
    lost: Annotated[list[ShortText], Meta(max_length=4096)] = []
    bad_clock_messages: Count = 0
    bad_done_messages: Count = 0
    wall_s: NonNegative = 0.0
    clock: ShortText = "lockstep"  # or "realtime"
    # A lockstep run without a fault (docs/swarm.md "Determinism"): its log is what any
    # other run of the scenario and seed logs. ``faults``: what made it not so.
    deterministic: bool = False
    faults: Annotated[list[ShortText], Meta(max_length=64)] = []
    # The guest gateway's denials by then: "<role> <message> <key kind>" -> count
    # (docs/security.md "Denials are counted").
    denied: Annotated[dict[ShortText, Count], Meta(max_length=1024)] = {}


class GroundEvent(msgspec.Struct, kw_only=True):
    """``ground/event``: what the ground station noticed (a vehicle lost, a command acked)."""

    t: Time
    kind: ShortText
    sysid: SysId | None = None
    detail: Text = ""


class RunLog(msgspec.Struct, kw_only=True):
    """``run/log``: a warning of the launcher of a swarm run (a participant lost, a tick
    that waited in vain for an answer), as its log line: ``level`` is Python's level name
    (``WARNING``, ``ERROR``), ``name`` the logger's, ``file`` and ``line`` where it was
    logged. The log writers turn each into a ``foxglove/log`` line (docs/foxglove.md)."""

    t: Time
    level: ShortText
    name: ShortText
    message: Text
    file: ShortText = ""
    line: Count = 0


class LinkChange(msgspec.Struct, kw_only=True, omit_defaults=True):
    """A query to ``vehicle/<id>/link/set`` (agents started with ``--link-changes``, as
    ``uavlink.testing``'s swarm starts them; docs/testing.md): from the agent's next tick
    on, its link from ``sender`` has the constant delay ``delay_s`` and the loss
    probability ``loss``. The agent's reply is the change with ``from_tick``, that tick."""

    sender: SysId
    delay_s: Annotated[float, Meta(ge=0.0, le=10.0)]
    loss: Annotated[float, Meta(ge=0.0, lt=1.0)] = 0.0
    from_tick: Count | None = None


PAYLOAD_TYPES: tuple[type[msgspec.Struct], ...] = (
    State,
    Control,
    Link,
    Status,
    FormationCommand,
    Obstacles,
    Clock,
    LockstepDone,
    GroundEvent,
    ClockSummary,
    RunLog,
)

_encoder = msgspec.json.Encoder()


def schema_name(payload_type: type[msgspec.Struct]) -> str:
    return f"uavlink.{payload_type.__name__}"


def json_schema(payload_type: type[msgspec.Struct]) -> dict[str, Any]:
    """Self-contained JSON Schema (draft 2020-12) of a payload type, the type at the top."""
    raw = msgspec.json.schema(payload_type)
    defs = dict(raw.get("$defs", {}))
    top = defs.pop(payload_type.__name__)
    schema: dict[str, Any] = {"$schema": "https://json-schema.org/draft/2020-12/schema", **top}
    if defs:
        schema["$defs"] = defs
    return schema


def schema_bytes(payload_type: type[msgspec.Struct]) -> bytes:
    return json.dumps(json_schema(payload_type), sort_keys=True).encode()


def encode(payload: msgspec.Struct) -> bytes:
    return _encoder.encode(payload)


def decode(data: bytes, payload_type: type[T]) -> T:
    """Decode and validate; raises ``msgspec.ValidationError``/``DecodeError`` on bad input.

    A payload nested too deeply for the decoder (msgspec raises ``RecursionError``) is a
    ``DecodeError`` too, so ``except msgspec.MsgspecError`` covers every bad payload.
    """
    try:
        return msgspec.json.decode(data, type=payload_type)
    except RecursionError:
        raise msgspec.DecodeError("JSON is nested too deeply") from None
