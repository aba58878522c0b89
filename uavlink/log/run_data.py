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

__all__ = ["RunData"]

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
