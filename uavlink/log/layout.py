"""Names a uavlink log is read by that are not Zenoh keys (docs/reference/mcap.md).

The run's metadata record, the topic prefix of payloads the recorder kept raw, and which
topics the log writers derive themselves from the recorded ones (Foxglove frames, fixes,
decoded MAVLink): a replay or an export tells those apart from recorded samples.
"""

from __future__ import annotations

from uavlink.bus.keys import parse_key

__all__ = ["INVALID_PREFIX", "RUN_METADATA", "is_derived_topic"]

RUN_METADATA = "uavlink.run"
# The recorder writes a payload that fails its kind's schema on ``_invalid/<topic>``, raw.
INVALID_PREFIX = "_invalid/"


def is_derived_topic(topic: str) -> bool:
    """Topics the log writers derive themselves (Foxglove, fixes, decoded MAVLink)."""
    parsed = parse_key(topic)
    if parsed is None:
        return False
    kind = parsed.kind
    if parsed.sysid is None:
        return kind in ("foxglove/tf", "foxglove/scene")
    return kind == "fix" or kind.startswith(("mavlink/down/", "mavlink/up/"))
