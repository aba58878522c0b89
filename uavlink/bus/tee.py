"""A vehicle's MAVLink of one tick in one put: the payload of ``vehicle/<id>/mavlink/tee``.

A lockstep vehicle tees what it exchanges with its agent onto Zenoh for the log
(docs/reference/zenoh-keys.md). Instead of one put per frame (about 3.3 per vehicle-tick:
its telemetry down, its agent's SET_ATTITUDE_TARGET up), it puts each tick's frames at once
as a sequence of records, each

    direction: uint8 (0: a frame the vehicle sent, ``mavlink/down``; 1: its agent's frame it
               took, ``mavlink/up``)
    time:      int64, little-endian: the simulation time in nanoseconds (as the 8-byte
               attachment of any other sample)
    length:    uint16, little-endian: the frame's size, 1 to :data:`MAX_FRAME`
    frame:     the MAVLink 2 frame, as it went over UDP

The recorder writes each record as its own message on ``vehicle/<id>/mavlink/down`` or
``…/up`` at that time, so a log holds what it held when every frame was a put.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

__all__ = ["DOWN", "KINDS", "MAX_FRAME", "UP", "pack", "unpack"]

DOWN, UP = 0, 1
KINDS = ("mavlink/down", "mavlink/up")  # by direction
MAX_FRAME = 280  # a MAVLink 2 frame's largest size: 12 + 255 + 2 + 13 (signed)
_RECORD = struct.Struct("<BqH")


def pack(records: Iterable[tuple[int, int, bytes]]) -> bytes:
    """The payload of ``(direction, time_ns, frame)`` records."""
    head = _RECORD.pack
    return b"".join(head(d, t, len(f)) + f for d, t, f in records)


def unpack(payload: bytes) -> list[tuple[int, int, bytes]] | None:
    """The records of a payload, or None if it is not a whole sequence of valid records
    (a direction other than 0 or 1, a length of 0 or over :data:`MAX_FRAME`, a record cut
    short): a peer's payload is taken whole or not at all."""
    records = []
    view = memoryview(payload)
    at, end, size = 0, len(payload), _RECORD.size
    unpack_from = _RECORD.unpack_from
    while at < end:
        if end - at < size:
            return None
        direction, t_ns, length = unpack_from(payload, at)
        at += size
        if direction > UP or not 0 < length <= MAX_FRAME or at + length > end:
            return None
        records.append((direction, t_ns, bytes(view[at : at + length])))
        at += length
    return records if records else None
