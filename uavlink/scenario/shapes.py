"""Formation shapes by name: the offsets ``d_i`` a ``shape`` + ``spacing_m`` formation gives.

Offsets are in the formation frame (forward, right, up; docs/scenarios.md, "Formations").
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FORMATION_SHAPES", "shape_offsets"]

FORMATION_SHAPES = ("line", "column", "v", "circle", "triangle")


def shape_offsets(
    shape: str, spacing: float, ids: list[int]
) -> dict[int, tuple[float, float, float]]:
    """Vehicle id → offset of formation ``shape`` with ``spacing`` metres between slots."""
    n = len(ids)
    k = np.arange(n, dtype=np.float64)
    # Slots are filled centre-out: the first vehicle at the centre (apex), then alternately
    # right and left (ahead and behind), so switching between shapes keeps the lateral order
    # and nobody crosses anybody.
    rank = np.ceil(k / 2)
    side = np.where(k % 2 == 1, 1.0, -1.0) * (k > 0)
    if n % 2 == 0:  # even count: no centre slot, shift by half a spacing
        lateral = (side * rank - 0.5) * spacing
    else:
        lateral = side * rank * spacing
    if shape == "line":  # abreast
        pts = np.stack([np.zeros(n), lateral, np.zeros(n)], axis=1)
    elif shape == "column":  # in trail, the first vehicle in front
        pts = np.stack([-k * spacing, np.zeros(n), np.zeros(n)], axis=1)
        pts[:, 0] -= pts[:, 0].mean()
    elif shape == "v":  # the first vehicle at the apex, arms swept back 45°
        arm = rank * spacing
        pts = np.stack([-arm, side * arm, np.zeros(n)], axis=1)
        pts[:, 0] -= pts[:, 0].mean()
    elif shape == "circle":
        radius = spacing / (2 * math.sin(math.pi / n)) if n > 1 else 0.0
        ang = 2 * math.pi * k / max(n, 1)
        pts = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)
    else:  # triangle: equilateral rows 1, 2, 3, ... behind the leader
        rows: list[tuple[float, float]] = []
        row = 0
        while len(rows) < n:
            for c in range(row + 1):
                rows.append((-row * spacing * math.sqrt(3) / 2, (c - row / 2) * spacing))
            row += 1
        pts = np.array([[x, y, 0.0] for x, y in rows[:n]])
        pts[:, 0] -= pts[:, 0].mean()
    return {vid: (float(p[0]), float(p[1]), float(p[2])) for vid, p in zip(ids, pts, strict=True)}
