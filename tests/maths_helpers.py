"""Helpers shared by the maths tests: random states within the paper's envelope."""

from __future__ import annotations

import numpy as np


def random_states(rng: np.random.Generator, n: int, gamma_max: float = 0.2) -> np.ndarray:
    """``(n, 6)`` states ``[x, y, z, V, χ, γ]``: ±1 km, 2–4 km up, 90–190 m/s, any heading."""
    return np.column_stack([
        rng.uniform(-1e3, 1e3, n), rng.uniform(-1e3, 1e3, n), rng.uniform(2e3, 4e3, n),
        rng.uniform(90, 190, n), rng.uniform(-3, 3, n), rng.uniform(-gamma_max, gamma_max, n),
    ])  # fmt: skip
