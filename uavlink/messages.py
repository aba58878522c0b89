"""Payload types of the Zenoh keys and MCAP channels (DESIGN §6, §8), with schema and codec.

Each payload is a msgspec Struct; :func:`json_schema` gives the JSON Schema that goes into
MCAP (schema name ``uavlink.<Type>``), :func:`encode`/:func:`decode` the UTF-8 JSON wire
form. Encoding is deterministic (shortest round-trip float repr, field order fixed), which
the determinism tests rely on.
"""

from __future__ import annotations

import json
from typing import Any, TypeVar

import msgspec

__all__ = [
    "PAYLOAD_TYPES",
    "Clock",
    "Control",
    "FormationCommand",
    "GroundEvent",
    "Link",
    "LinkSample",
    "LockstepDone",
    "Obstacles",
    "Sphere",
    "State",
    "Status",
    "decode",
    "encode",
    "json_schema",
    "schema_bytes",
    "schema_name",
]

Vec3 = list[float]
T = TypeVar("T", bound=msgspec.Struct)


class State(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/state``: the state agents exchange (model frame, DESIGN §3)."""

    sysid: int
    seq: int
    t: float
    p: Vec3
    v: Vec3


class Control(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/control``: Eq. 11's ``u`` and its parts, the setpoint, saturation.

    ``u`` is what went into the inversion (navigation part limited), ``u_achieved`` what
    the clamped setpoint ``[phi, L, T]`` really gives; ``saturation`` is the
    :class:`uavlink.inversion.Saturation` mask and ``saturated`` its flag names.
    """

    sysid: int
    seq: int
    t: float
    formation_id: int
    u: Vec3
    u_G: Vec3
    u_O: Vec3
    u_R: Vec3
    u_achieved: Vec3
    phi: float
    L: float
    T: float
    saturation: int
    saturated: list[str]


class LinkSample(msgspec.Struct, kw_only=True):
    """One incoming link: the sample used (None before any), delay used, target τ, losses."""

    id: int
    sample_t: float | None
    delay_s: float | None
    tau_s: float
    lost: int
    dropped: bool


class Link(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/link``: per neighbour, what the receiver used this tick."""

    sysid: int
    seq: int
    t: float
    neighbours: list[LinkSample]


class Status(msgspec.Struct, kw_only=True):
    """``vehicle/<id>/status``: the agent's view (active formation, mode, errors)."""

    sysid: int
    seq: int
    t: float
    formation_id: int
    mode: str
    errors: list[str] = []
    deadline_misses: int = 0
    bad_input: dict[str, int] = {}  # a peer's input dropped, per kind (docs/swarm.md)


class FormationCommand(msgspec.Struct, kw_only=True):
    """``ground/formation``: a reconfiguration, effective from ``t_start``.

    ``offsets`` are ``d_i`` in the model frame by sysid (as strings, JSON object keys);
    ``offsets_frame`` the same in the formation frame (forward, right, up); ``p0`` is
    ``p_0(t_start)`` and ``v0`` the constant reference velocity.
    """

    id: int
    name: str
    t_start: float
    offsets: dict[str, Vec3]
    offsets_frame: dict[str, Vec3]
    p0: Vec3
    v0: Vec3


class Sphere(msgspec.Struct, kw_only=True):
    c: Vec3
    r: float


class Obstacles(msgspec.Struct, kw_only=True):
    """``obstacles``: bounding spheres (Section 3.2)."""

    t: float
    spheres: list[Sphere]


class Clock(msgspec.Struct, kw_only=True, omit_defaults=True):
    """``clock``: the lockstep tick and its simulation time; ``final`` marks the run's end."""

    tick: int
    t: float
    final: bool = False


class LockstepDone(msgspec.Struct, kw_only=True):
    """``lockstep/<role>/<id>``: a participant finished ``tick``; its deadline misses so far."""

    role: str
    id: int
    tick: int
    deadline_misses: int = 0


class GroundEvent(msgspec.Struct, kw_only=True):
    """``ground/event``: what the ground station noticed (a vehicle lost, a command acked)."""

    t: float
    kind: str
    sysid: int | None = None
    detail: str = ""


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
    """Decode and validate; raises ``msgspec.ValidationError``/``DecodeError`` on bad input."""
    return msgspec.json.decode(data, type=payload_type)
