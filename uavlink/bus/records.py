"""A process's log records of one tick in one put: the payload of ``records/<role>/<id>``.

A vehicle process puts the MAVLink its vehicles exchanged with their agents (the MAVLink
tee), an agent process its agents' ``control`` and ``link`` payloads, once per tick for
all the vehicles it hosts, instead of one put per frame or per payload
(docs/reference/zenoh-keys.md, "Records"). ``<id>`` is the lowest vehicle id the process
hosts. The payload is a sequence of records, each

    sysid:  uint32, little-endian: the vehicle (1 … 2²⁰−1)
    kind:   uint8: an index into :data:`KINDS`, one of its role's (:data:`ROLE_KINDS`)
    time:   int64, little-endian: the simulation time in nanoseconds (as the 8-byte
            attachment of any other sample)
    length: uint32, little-endian: the payload's size, 1 to its kind's largest
    payload: a MAVLink 2 frame as it went over UDP, or a JSON payload as it would have been
            put on ``vehicle/<sysid>/<kind>``

The recorder writes each record as a message on ``vehicle/<sysid>/<kind>`` at its time,
so a log holds what it held when each was a put of its own.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterable
from typing import Any

from uavlink.bus.keys import key
from uavlink.bus.session import declare_publisher, sim_time_attachment_ns

__all__ = [
    "CONTROL",
    "DOWN",
    "KINDS",
    "LINK",
    "MAX_FRAME",
    "MAX_JSON",
    "MAX_SYSID",
    "ROLE_KINDS",
    "UP",
    "Records",
    "pack",
    "records_key",
    "unpack",
]

_log = logging.getLogger(__name__)

DOWN, UP, CONTROL, LINK = 0, 1, 2, 3
# by kind index: the key kind of vehicle/<sysid>/<kind> each record stands for
KINDS = ("mavlink/down", "mavlink/up", "control", "link")
# what each role's records may hold (its access-control grants, docs/security.md)
ROLE_KINDS = {"vehicle": frozenset((DOWN, UP)), "agent": frozenset((CONTROL, LINK))}
MAX_FRAME = 280  # a MAVLink 2 frame's largest size: 12 + 255 + 2 + 13 (signed)
MAX_JSON = 1 << 20  # a control or link payload (a link of 2²⁰ ids would not fit a tick)
MAX_SYSID = (1 << 20) - 1
_MAX_SIZE = (MAX_FRAME, MAX_FRAME, MAX_JSON, MAX_JSON)
_RECORD = struct.Struct("<IBqI")


def records_key(swarm: str, role: str, ident: int) -> str:
    """``uavlink/<swarm>/records/<role>/<ident>``: the records of the process whose lowest
    vehicle id is ``ident``."""
    return key(swarm, f"records/{role}/{ident}")


def pack(records: Iterable[tuple[int, int, int, bytes]]) -> bytes:
    """The payload of ``(sysid, kind, time_ns, payload)`` records."""
    head = _RECORD.pack
    return b"".join(head(s, k, t, len(p)) + p for s, k, t, p in records)


def unpack(payload: bytes, role: str) -> list[tuple[int, int, int, bytes]] | None:
    """The records of a payload put by ``role``, or None if it is not a whole sequence of
    valid records (a vehicle id out of range, a kind not ``role``'s, a length of 0 or over
    its kind's largest, a record cut short): a peer's payload is taken whole or not at
    all."""
    allowed = ROLE_KINDS.get(role)
    if allowed is None:
        return None
    records = []
    view = memoryview(payload)
    at, end, size = 0, len(payload), _RECORD.size
    unpack_from = _RECORD.unpack_from
    while at < end:
        if end - at < size:
            return None
        sysid, kind, t_ns, length = unpack_from(payload, at)
        at += size
        if (
            kind not in allowed
            or not 0 < sysid <= MAX_SYSID
            or not 0 < length <= _MAX_SIZE[kind]
            or at + length > end
        ):
            return None
        records.append((sysid, kind, t_ns, bytes(view[at : at + length])))
        at += length
    return records if records else None


class Records:
    """A process's records, kept until :meth:`flush` puts them in one sample on
    ``records/<role>/<ident>`` (at the last one's time). Its publisher lives as long as the
    session: ``close_session`` sends its tail before closing."""

    def __init__(self, session: Any, swarm: str, role: str, ident: int) -> None:
        self._allowed = ROLE_KINDS[role]
        self._pub = declare_publisher(session, records_key(swarm, role, ident))
        self._records: list[tuple[int, int, int, bytes]] = []
        self.errors = 0  # records a put failed to send (the session closing)

    def add(self, sysid: int, kind: int, t_ns: int, payload: bytes) -> None:
        assert kind in self._allowed, kind
        self._records.append((sysid, kind, t_ns, payload))

    def extend(self, records: Iterable[tuple[int, int, int, bytes]]) -> None:
        self._records += records

    def flush(self) -> None:
        """Put the records kept so far, if any, in one sample."""
        records = self._records
        if not records:
            return
        self._records = []
        try:
            self._pub.put(pack(records), attachment=sim_time_attachment_ns(records[-1][2]))
        except Exception:  # the session is closing: the log loses them, the flight goes on
            self.errors += len(records)
            _log.debug("records put failed", exc_info=True)
