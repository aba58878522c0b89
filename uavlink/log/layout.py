"""Names a uavlink log is read by that are not Zenoh keys (docs/reference/mcap.md).

The run's metadata record, the clock's (and what it says of the run's determinism), and
the topic prefix of payloads the recorder kept raw (which topics the log writers derive
themselves: :func:`uavlink.bus.channels.is_derived_topic`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

__all__ = [
    "CLOCK_METADATA",
    "INVALID_PREFIX",
    "RUN_METADATA",
    "RunDeterminism",
    "clock_metadata",
    "run_determinism",
    "run_epoch_ns",
]

RUN_METADATA = "uavlink.run"
CLOCK_METADATA = "uavlink.clock"  # the swarm clock's final statistics (``clock/stats``)
# The recorder writes a payload that fails its kind's schema on ``_invalid/<topic>``, raw.
INVALID_PREFIX = "_invalid/"


def clock_metadata(stats: Mapping[str, object]) -> dict[str, str]:
    """The ``uavlink.clock`` metadata of a clock's ``clock/stats`` fields: texts as they are,
    numbers, flags and lists as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in stats.items()}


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


@dataclass(frozen=True)
class RunDeterminism:
    """What a swarm log's ``uavlink.clock`` metadata says of the run (docs/swarm.md,
    "Determinism"): its clock (``lockstep`` or ``realtime``), whether it is a clean
    deterministic run, and the faults that made it not one."""

    clock: str
    deterministic: bool
    faults: tuple[str, ...]

    def describe(self) -> str:
        if self.deterministic:
            return "a clean deterministic lockstep run"
        if self.clock == "realtime" and not self.faults:
            return "a real-time run (not deterministic by design)"
        return "NOT a clean deterministic run: " + "; ".join(self.faults or ("(no reason)",))


def run_determinism(
    metadata: Iterable[tuple[str, Mapping[str, str]]],
) -> RunDeterminism | None:
    """The :class:`RunDeterminism` of a log's metadata records; None where the clock wrote
    none (a batch log, a recorder run without a clock, a log from before the field)."""
    for name, values in metadata:
        if name != CLOCK_METADATA or "deterministic" not in values:
            continue
        try:
            faults = json.loads(values.get("faults") or "[]")
        except ValueError:
            faults = [f"unreadable faults: {values.get('faults', '')[:80]}"]
        if not isinstance(faults, list):
            faults = [str(faults)]
        deterministic = values["deterministic"].lower() == "true"
        return RunDeterminism(
            values.get("clock", "lockstep"), deterministic, tuple(map(str, faults))
        )
    return None
