"""What a log holds about a run, as arrays: what the report reads (``uavlink.analysis.report``).

Built by reading a log back (``uavlink.analysis.report.load_run``) or, for the batch
engine, from what it kept in memory as it wrote its log (``BatchResult.run``); a test
checks that the two are the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uavlink.bus.messages import FormationCommand

__all__ = ["LOG_EVERY_KEY", "LOG_RATE_KEY", "RunData", "log_every_ticks", "log_rate_metadata"]

# ``uavlink.run`` metadata keys of ``uavlink run --log-rate`` (docs/logs.md): the per-tick
# channels (state, control, link) hold the ticks whose seq is a multiple of this many ticks
LOG_EVERY_KEY = "log_every_ticks"
LOG_RATE_KEY = "log_rate_hz"  # the same as a rate: 1 / (log_every_ticks · control period)

FloatArray = NDArray[np.float64]


@dataclass
class RunData:
    """What a log holds about a run, as arrays on a common time grid.

    ``t`` ``(K,)`` are the state sample times shared by every vehicle; ``p``, ``v``
    ``(K, N, 3)``; ``ids`` the sysids in column order.
    """

    metadata: dict[str, str]
    ids: list[int]
    t: FloatArray
    p: FloatArray
    v: FloatArray
    formations: list[FormationCommand]
    obstacles: list[tuple[FloatArray, float]]
    control_samples: int = 0
    saturated_samples: int = 0
    deadline_misses: int = 0
    warnings: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)  # what a damaged log lost (LogScan.problems)
    t_span: tuple[float, float] | None = None  # first and last state time of any vehicle


def log_rate_metadata(period_ms: int | float, every: int) -> dict[str, str]:
    """The ``uavlink.run`` entries saying which ticks the per-tick channels hold."""
    return {LOG_EVERY_KEY: str(int(every)), LOG_RATE_KEY: repr(1000.0 / (period_ms * every))}


def log_every_ticks(metadata: dict[str, str]) -> int:
    """M of a log's ``uavlink.run`` metadata (1, every tick, for logs that do not say, or
    say something that is not a positive integer)."""
    value = metadata.get(LOG_EVERY_KEY, "1")
    return int(value) if value.isdigit() and int(value) >= 1 else 1
