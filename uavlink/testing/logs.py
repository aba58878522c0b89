"""A log's channel as typed records, for assertions in tests (docs/testing.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from uavlink.log.walk import LogWalk

__all__ = ["read_channel"]


def read_channel(log: str | Path, channel: str, sysid: int | None = None) -> list[Any]:
    """The payloads of one kind of key in a uavlink MCAP log, decoded to their types
    (docs/reference/mcap.md), in log-time order.

    ``channel`` is a key kind: ``"state"``, ``"control"``, ``"link"``, ``"status"``,
    ``"ground/formation"``, ``"obstacles"``, ``"clock"``, …; ``sysid`` keeps one vehicle's.
    Each record is a msgspec struct of ``uavlink.bus.messages`` (``State`` has ``sysid``,
    ``seq``, ``t``, ``p``, ``v``). Payloads that fail their schema are left out, as every
    uavlink tool leaves them out. ``KeyError`` for a kind without a payload type (such as
    ``mavlink/down``, raw MAVLink frames: read those with ``uavlink.log.reader.read_messages``).
    """
    walk = LogWalk(log, [channel])
    return [record.payload for record in walk.records() if sysid is None or record.sysid == sysid]
