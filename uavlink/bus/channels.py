"""The registry of channel kinds: every key kind a swarm publishes and a log holds.

One :class:`ChannelKind` per kind says its payload type, whether it is per vehicle, when it
is published, who publishes it, whether the log writers derive it from other channels, and
whether a payload must name its topic's vehicle. The recorder, the log walk (report,
verify, replay), the ground station, the agent and both engines read this table: adding a
channel is one entry here plus its payload type in :mod:`uavlink.bus.messages`
(docs/architecture.md, "Adding a channel"); docs/reference/zenoh-keys.md lists them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import msgspec

from uavlink.bus.keys import parse_key
from uavlink.bus.messages import (
    Clock,
    ClockSummary,
    Control,
    FormationCommand,
    GroundEvent,
    Link,
    LockstepDone,
    Obstacles,
    RunLog,
    State,
    Status,
)

__all__ = [
    "CHANNELS",
    "MAVLINK_KINDS",
    "ChannelKind",
    "channel_kind",
    "is_derived_topic",
    "is_logged_topic",
    "kinds",
    "payload_type",
]

Cadence = Literal["tick", "change", "event"]
Publisher = Literal["agent", "vehicle", "ground", "clock", "launcher", "participants", "recorder"]


@dataclass(frozen=True, slots=True)
class ChannelKind:
    """One key kind (``vehicle/<id>/<name>`` if ``per_vehicle``, else ``<name>``).

    ``payload``: its JSON payload's Struct; None for raw MAVLink frames and for the derived
    channels whose schemas are Foxglove's. ``cadence``: ``"tick"``, one payload per control
    tick (what ``--log-rate`` decimates); ``"change"``, when its value changes; ``"event"``,
    when something happens (a frame, a command). ``publisher``: the role that publishes it in
    a swarm (a vehicle that no uavlink agent flies publishes its own ``state``;
    ``participants``: every vehicle, agent and the ground station; ``launcher``: the
    ``uavlink run`` process, which also runs the clock). ``derived``:
    the log writers make it from other channels (the recorder never records it from the bus;
    replay does not republish it); a name ending in ``/*`` is a family (one topic per MAVLink
    message). ``names_vehicle``: the payload's ``sysid`` must be its topic's vehicle.
    ``logged``: the recorder writes it (false: the bus's own protocol, whose outcome other
    channels hold).
    """

    name: str
    payload: type[msgspec.Struct] | None
    per_vehicle: bool
    cadence: Cadence
    publisher: Publisher
    derived: bool = False
    names_vehicle: bool = False
    logged: bool = True


CHANNELS: tuple[ChannelKind, ...] = (
    ChannelKind("state", State, True, "tick", "agent", names_vehicle=True),
    ChannelKind("control", Control, True, "tick", "agent", names_vehicle=True),
    ChannelKind("link", Link, True, "tick", "agent"),
    ChannelKind("status", Status, True, "change", "agent", names_vehicle=True),
    ChannelKind("mavlink/down", None, True, "event", "vehicle"),
    ChannelKind("mavlink/up", None, True, "event", "vehicle"),
    # records/<role>/<id>: a process's records of one tick in one put (uavlink.bus.records):
    # its vehicles' MAVLink, its agents' control and link; not logged as itself: the
    # recorder writes each record on the vehicle/<sysid>/<kind> it stands for
    ChannelKind("records/*", None, False, "tick", "participants", logged=False),
    ChannelKind("ground/formation", FormationCommand, False, "event", "ground"),
    ChannelKind("ground/event", GroundEvent, False, "event", "ground"),
    ChannelKind("obstacles", Obstacles, False, "change", "ground"),
    ChannelKind("clock", Clock, False, "tick", "clock"),
    ChannelKind("clock/stats", ClockSummary, False, "event", "clock"),
    # lockstep/<role>/<id>: each participant's report that it finished a tick (docs/swarm.md);
    # not logged: the clock's protocol, whose outcome is clock/stats and each status's misses
    ChannelKind("lockstep/*", LockstepDone, False, "tick", "participants", logged=False),
    # the launcher's warnings (lost participants, unanswered ticks), for the Log panel
    ChannelKind("run/log", RunLog, False, "event", "launcher"),
    # Derived by the log writers (docs/foxglove.md, docs/logs.md).
    ChannelKind("fix", None, True, "tick", "recorder", derived=True),
    ChannelKind("mavlink/down/*", None, True, "event", "recorder", derived=True),
    ChannelKind("mavlink/up/*", None, True, "event", "recorder", derived=True),
    ChannelKind("foxglove/tf", None, False, "tick", "recorder", derived=True),
    ChannelKind("foxglove/scene", None, False, "tick", "recorder", derived=True),
    # foxglove.Log lines: STATUSTEXT, ground events, agents' errors, the launcher's warnings
    ChannelKind("foxglove/log", None, False, "event", "recorder", derived=True),
)

_BY_NAME = {c.name: c for c in CHANNELS}
_FAMILIES = [(c.name.removesuffix("*"), c) for c in CHANNELS if c.name.endswith("/*")]
# The raw MAVLink kinds of a log: one MAVLink 2 frame per message, no schema.
MAVLINK_KINDS = frozenset(
    c.name for c in CHANNELS if c.name.startswith("mavlink/") and c.logged and not c.derived
)


def channel_kind(name: str, *, per_vehicle: bool | None = None) -> ChannelKind | None:
    """The registry entry of key kind ``name`` (a family's member too: ``mavlink/down/HEARTBEAT``);
    None if uavlink has no such kind (or, with ``per_vehicle``, not of that scope)."""
    entry = _BY_NAME.get(name)
    if entry is None:
        entry = next((f for p, f in _FAMILIES if name.startswith(p) and len(name) > len(p)), None)
    if entry is None or (per_vehicle is not None and entry.per_vehicle != per_vehicle):
        return None
    return entry


def payload_type(name: str) -> type[msgspec.Struct]:
    """The payload type of a key kind that has one (KeyError otherwise)."""
    entry = channel_kind(name)
    if entry is None or entry.payload is None:
        raise KeyError(f"key kind {name!r} has no payload type")
    return entry.payload


def kinds(**where: object) -> tuple[str, ...]:
    """The names of the recorded (not derived) kinds whose fields equal ``where``:
    ``kinds(publisher="agent")``, ``kinds(cadence="tick")``."""
    return tuple(
        c.name
        for c in CHANNELS
        if not c.derived and all(getattr(c, field) == value for field, value in where.items())
    )


def is_derived_topic(topic: str) -> bool:
    """Topics the log writers derive themselves (Foxglove frames, fixes, decoded MAVLink)."""
    parsed = parse_key(topic)
    if parsed is None:
        return False
    entry = channel_kind(parsed.kind, per_vehicle=parsed.sysid is not None)
    return entry is not None and entry.derived


def is_logged_topic(topic: str) -> bool:
    """Whether the recorder writes ``topic`` (not a kind of the bus's own protocol, such as
    the lockstep reports); a topic of no known kind is logged."""
    parsed = parse_key(topic)
    if parsed is None:
        return True
    entry = channel_kind(parsed.kind, per_vehicle=parsed.sysid is not None)
    return entry is None or entry.logged
