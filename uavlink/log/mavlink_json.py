"""A log's MAVLink channels (docs/logs.md, docs/foxglove.md): the raw ones and each raw
frame again as JSON.

:func:`mavlink_channel` registers a raw ``vehicle/<id>/mavlink/down|up`` channel (one
MAVLink 2 frame per message, :data:`MAVLINK_ENCODING`) with its dialect in the channel's
metadata, and :func:`attach_dialect` attaches the dialect's XML: what the recorder and the
batch engine write alike.

:class:`MavlinkJsonWriter` decodes every raw MAVLink 2 frame of a ``mavlink/down|up``
channel (pymavlink's ``common`` dialect) and writes it on ``<raw topic>/<MESSAGE>`` as
``msg.to_dict()`` JSON (NaN, MAVLink's "unknown", as ``null``), with a JSON Schema named
``uavlink.mavlink.<MESSAGE>`` generated from the dialect's field types
(:func:`mavlink_json_schema`).
"""

from __future__ import annotations

import re
from importlib import resources
from typing import Any

import msgspec

from uavlink.log.mavlink_decode import message_fields
from uavlink.log.writer import LogWriter

__all__ = [
    "MAVLINK_DIALECT",
    "MAVLINK_ENCODING",
    "MAVLINK_SCHEMA_PREFIX",
    "MavlinkJsonWriter",
    "attach_dialect",
    "dialect_files",
    "mavlink_channel",
    "mavlink_json_schema",
]

# uavlink.mavlink speaks pymavlink.dialects.v20.common; its XML (and includes) is attached.
MAVLINK_DIALECT = "common"
MAVLINK_ENCODING = "mavlink2"  # one raw MAVLink 2 frame per message (docs/logs.md)

MAVLINK_SCHEMA_PREFIX = "uavlink.mavlink."
_json = msgspec.json.Encoder()  # NaN/inf become null; never raises on floats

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
    """Decodes raw MAVLink 2 frames and writes each on ``<raw topic>/<MESSAGE>`` as JSON:
    ``msg.to_dict()``'s fields, decoded from precompiled layouts
    (:func:`~uavlink.log.mavlink_decode.decode_fields`; pymavlink's own decode for what
    those leave to it)."""

    def __init__(self, log: LogWriter) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.log = log
        self._codec = mavlink.MAVLink(None)
        self._channels: dict[tuple[str, str], int] = {}
        self.undecodable = 0
        # the last frame's fields (msg.to_dict()), None if it did not decode
        self.last_fields: dict[str, Any] | None = None

    def frame(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> str | None:
        """Write one frame's decoded message; its type name, or None if it does not decode."""
        try:
            name, fields, cls = message_fields(data, self._codec)
        except Exception:  # a damaged or unknown frame: the raw channel still has it
            self.undecodable += 1
            self.last_fields = None
            return None
        self.last_fields = fields
        cid = self._channels.get((topic, name))
        if cid is None:
            schema = self.log.schema(
                f"{MAVLINK_SCHEMA_PREFIX}{name}", "jsonschema", _mavlink_schema_bytes(cls)
            )
            cid = self.log.register_channel(f"{topic}/{name}", "json", schema)
            self._channels[(topic, name)] = cid
        self.log.write_message(cid, log_time_ns, publish_time_ns, _json.encode(fields))
        return name


def dialect_files(dialect: str = MAVLINK_DIALECT) -> list[tuple[str, bytes]]:
    """``(file name, XML)`` of a pymavlink v2.0 dialect and everything it includes."""
    folder = resources.files("pymavlink").joinpath("dialects", "v20")
    out: list[tuple[str, bytes]] = []
    todo = [f"{dialect}.xml"]
    while todo:
        name = todo.pop(0)
        if any(name == done for done, _ in out):
            continue
        data = folder.joinpath(name).read_bytes()
        out.append((name, data))
        todo += re.findall(r"<include>\s*([^<\s]+)\s*</include>", data.decode("utf-8"))
    return out


def attach_dialect(log: LogWriter) -> None:
    """Attach the dialect's XML files as ``mavlink/<file>`` (what the raw frames speak)."""
    for name, data in dialect_files():
        log.attachment(f"mavlink/{name}", "application/xml", data)


def mavlink_channel(log: LogWriter, topic: str, kind: str, sysid: int | None) -> int:
    """Register the raw MAVLink channel ``topic`` of key kind ``kind`` (``mavlink/down`` or
    ``mavlink/up``) of vehicle ``sysid``; its channel id."""
    metadata = {
        "dialect": MAVLINK_DIALECT,
        "dialect_attachment": f"mavlink/{MAVLINK_DIALECT}.xml",
        "direction": kind.removeprefix("mavlink/"),
        "sysid": "" if sysid is None else str(sysid),
    }
    return log.register_channel(topic, MAVLINK_ENCODING, 0, metadata)
