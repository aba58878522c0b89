"""Names a uavlink log is read by that are not Zenoh keys (docs/reference/mcap.md).

The run's metadata record, the topic prefix of payloads the recorder kept raw, and which
topics the log writers derive themselves from the recorded ones (Foxglove frames, fixes,
decoded MAVLink): a replay or an export tells those apart from recorded samples.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from uavlink.bus.keys import parse_key

__all__ = ["INVALID_PREFIX", "RUN_METADATA", "is_derived_topic", "run_epoch_ns"]

RUN_METADATA = "uavlink.run"
# The recorder writes a payload that fails its kind's schema on ``_invalid/<topic>``, raw.
INVALID_PREFIX = "_invalid/"


def run_epoch_ns(
    metadata: Mapping[str, str] | Iterable[tuple[str, Mapping[str, str]]],
) -> int | None:
    """The run's epoch (the log time of simulation time 0) from its ``uavlink.run`` values, or
    from a log's metadata records (the first ``uavlink.run`` with one); None if there is none."""
    records = [(RUN_METADATA, metadata)] if isinstance(metadata, Mapping) else metadata
    for name, values in records:
        if name == RUN_METADATA and values.get("epoch_ns", "").isdigit():
            return int(values["epoch_ns"])
    return None


def is_derived_topic(topic: str) -> bool:
    """Topics the log writers derive themselves (Foxglove, fixes, decoded MAVLink)."""
    parsed = parse_key(topic)
    if parsed is None:
        return False
    kind = parsed.kind
    if parsed.sysid is None:
        return kind in ("foxglove/tf", "foxglove/scene")
    return kind == "fix" or kind.startswith(("mavlink/down/", "mavlink/up/"))
