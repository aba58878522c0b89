"""MAVLink 2 frames to the fields of their message, without pymavlink's message objects.

The log writers decode every raw frame they log (:class:`~uavlink.log.mavlink_json.MavlinkJsonWriter`);
pymavlink's ``MAVLink.decode`` builds a message object, its header and buffers, and its
``to_dict`` reads every field back through ``format_attr``: most of a frame's cost. Here a
frame of the common dialect is decoded from layouts precompiled from pymavlink's own
message classes (the ``struct`` unpacker, the wire order, array lengths and CRC extra of
each message id), to the same dict ``msg.to_dict()`` gives, key for key and value for value
(``tests/unit/test_mavlink_decode.py`` compares them over every message of the dialect with
random payloads, truncated payloads and damaged frames).

:func:`decode_fields` takes an unsigned or signed MAVLink 2 frame of a known message; it
returns None for what it leaves to pymavlink (a MAVLink 1 frame, an unknown message id),
and raises :class:`FrameError` where pymavlink's decode raises (a length that does not fit
the frame, a bad CRC).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

try:  # pymavlink's own fast CRC when installed (a dependency of its recent releases)
    from fastcrc import crc16

    def _crc(data: bytes) -> int:
        return int(crc16.mcrf4xx(data))

except ImportError:  # pragma: no cover - the pure-Python CRC pymavlink falls back to

    def _crc(data: bytes) -> int:
        return int(mavlink.x25crc(data).crc)


__all__ = ["FrameError", "decode_fields", "message_fields"]

_V2_MAGIC = 0xFD
_HEADER = 10  # MAVLink 2 header bytes (the magic included)
_SIGNED = 0x01  # incompat_flags bit: a 13-byte signature follows the CRC
_SIGNATURE = 13


class FrameError(ValueError):
    """A frame pymavlink's decode refuses (its length, its CRC)."""


@dataclass(frozen=True, slots=True)
class _Layout:
    name: str
    unpacker: struct.Struct
    crc_extra: int
    fieldnames: tuple[str, ...]
    # per field in fieldnames order: (first index in the unpacked tuple, length, is array)
    slices: tuple[tuple[int, int, bool], ...]


def _layout(cls: Any) -> _Layout:
    """A message class's layout, as pymavlink's decode reads it."""
    lengths, orders = list(cls.lengths), list(cls.orders)
    slices = []
    for order in orders:
        first = sum(lengths[:order])
        length = lengths[order]
        slices.append((first, length, length > 1))
    return _Layout(
        name=cls.msgname,
        unpacker=cls.unpacker,
        crc_extra=int(cls.crc_extra),
        fieldnames=tuple(cls.fieldnames),
        slices=tuple(slices),
    )


_LAYOUTS: dict[int, _Layout] = {
    msgid: _layout(cls) for msgid, cls in mavlink.mavlink_map.items() if msgid >= 0
}


def decode_fields(frame: bytes) -> tuple[str, dict[str, Any]] | None:
    """``(message name, msg.to_dict())`` of a MAVLink 2 ``frame``; None for a frame left
    to pymavlink (MAVLink 1, an unknown id); :class:`FrameError` for a bad one."""
    n = len(frame)
    if n < _HEADER + 2 or frame[0] != _V2_MAGIC:
        return None
    signature = _SIGNATURE if frame[2] & _SIGNED else 0
    length = frame[1]
    if length != n - (_HEADER + 2 + signature):
        raise FrameError(f"length {length} does not fit a {n}-byte frame")
    layout = _LAYOUTS.get(frame[7] | frame[8] << 8 | frame[9] << 16)
    if layout is None:
        return None
    end = _HEADER + length
    if _crc(bytes(frame[1:end]) + bytes((layout.crc_extra,))) != (frame[end] | frame[end + 1] << 8):
        raise FrameError(f"bad CRC in a {layout.name}")
    size = layout.unpacker.size
    payload = bytes(frame[_HEADER:end])
    if len(payload) < size:  # MAVLink 2 drops trailing zero bytes
        payload += bytes(size - len(payload))
    values = layout.unpacker.unpack(payload[:size])
    fields: dict[str, Any] = {"mavpackettype": layout.name}
    for name, (first, count, array) in zip(layout.fieldnames, layout.slices, strict=True):
        value = values[first]
        if isinstance(value, bytes):  # a char array (one ``s`` item), as its class reads it
            value = value.split(b"\x00", 1)[0].decode("ascii", errors="replace")
        elif array:
            value = list(values[first : first + count])
        fields[name] = value
    return layout.name, fields


_CLASSES = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}


def message_fields(frame: bytes, codec: Any) -> tuple[str, dict[str, Any], Any]:
    """``(name, msg.to_dict(), message class)`` of one frame: :func:`decode_fields`, else
    pymavlink's ``codec.decode`` for what it leaves (MAVLink 1, an unknown id); raises on a
    frame neither decodes."""
    decoded = decode_fields(frame)
    if decoded is not None:
        return decoded[0], decoded[1], _CLASSES[decoded[0]]
    msg = codec.decode(bytearray(frame))
    return str(msg.get_type()), msg.to_dict(), type(msg)
