"""MAVLink telemetry logs (``.tlog``) from a log's raw MAVLink channels (docs/logs.md).

A tlog is what MAVProxy, QGroundControl, MAVExplorer and ``mavlogdump.py`` read: each
MAVLink frame preceded by its time, 8 bytes, big-endian, microseconds since the Unix
epoch (MAVProxy writes ``struct.pack('>Q', int(time.time() * 1e6))`` before each frame).
:func:`write_tlog` writes one tlog for all the vehicles of a log: the frames of every
``mavlink2`` channel (``vehicle/<id>/mavlink/down`` and ``.../up``), both directions
interleaved in log-time order as a ground station on all the links would have logged them;
each frame's sysid says whose it is. The stamp is the frame's MCAP ``log_time`` (the run's
epoch, a wall-clock time, plus the simulation time), in µs.

Only whole frames are written: the bytes of a message must be exactly one MAVLink 1 or 2
frame whose CRC checks in the common dialect; anything else (a cut datagram, an unknown
message id) is counted and left out, since a tlog reader would lose its place on it.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import BinaryIO

from uavlink.log.mavlink_json import MAVLINK_ENCODING
from uavlink.log.reader import LogMessage

__all__ = ["MAVLINK_ENCODING", "TlogSummary", "frame_length", "write_tlog"]

_STAMP = struct.Struct(">Q")
_V2_MAGIC, _V1_MAGIC = 0xFD, 0xFE
_V2_SIGNED = 0x01  # incompat_flags bit: a 13-byte signature follows the CRC


@dataclass
class TlogSummary:
    """What :func:`write_tlog` wrote: frames per vehicle sysid, and what it left out."""

    frames: int = 0
    by_sysid: dict[int, int] = field(default_factory=dict)
    left_out: int = 0  # messages of a raw channel that are not one whole, valid frame


def frame_length(data: bytes) -> int | None:
    """The length of the MAVLink frame ``data`` starts with, from its header (None if
    ``data`` does not start with a whole header)."""
    if len(data) >= 10 and data[0] == _V2_MAGIC:
        return 10 + data[1] + 2 + (13 if data[2] & _V2_SIGNED else 0)
    if len(data) >= 6 and data[0] == _V1_MAGIC:
        return 6 + data[1] + 2
    return None


def write_tlog(
    messages: Iterable[LogMessage],
    out: BinaryIO,
    progress: Callable[[int], None] | None = None,
) -> TlogSummary:
    """Write every whole frame of the ``mavlink2`` messages among ``messages`` (in the
    order given: a log's log-time order) to ``out`` as a tlog; other messages are skipped.
    ``progress`` (if given) is called with each message's log time in ns."""
    from pymavlink.dialects.v20 import common as mavlink

    codec = mavlink.MAVLink(None)  # no signing key: signed frames are kept as they are
    summary = TlogSummary()
    for msg in messages:
        if progress is not None:
            progress(msg.log_time_ns)
        if msg.message_encoding != MAVLINK_ENCODING:
            continue
        data = msg.data
        if frame_length(data) != len(data):
            summary.left_out += 1
            continue
        try:
            frame = codec.decode(bytearray(data))  # checks the CRC (and the message id)
        except Exception:  # a peer's bad bytes: counted, never raised
            summary.left_out += 1
            continue
        out.write(_STAMP.pack(max(msg.log_time_ns, 0) // 1000))
        out.write(data)
        summary.frames += 1
        sysid = frame.get_srcSystem()
        summary.by_sysid[sysid] = summary.by_sysid.get(sysid, 0) + 1
    return summary
