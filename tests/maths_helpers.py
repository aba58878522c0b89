"""Helpers shared by the tests: random states within the paper's envelope, line fits."""

from __future__ import annotations

import numpy as np


def random_states(rng: np.random.Generator, n: int, gamma_max: float = 0.2) -> np.ndarray:
    """``(n, 6)`` states ``[x, y, z, V, χ, γ]``: ±1 km, 2–4 km up, 90–190 m/s, any heading."""
    return np.column_stack([
        rng.uniform(-1e3, 1e3, n), rng.uniform(-1e3, 1e3, n), rng.uniform(2e3, 4e3, n),
        rng.uniform(90, 190, n), rng.uniform(-3, 3, n), rng.uniform(-gamma_max, gamma_max, n),
    ])  # fmt: skip


def fit_slope(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of ``y`` against ``x`` over ``(x, y)`` samples.

    Pacing checks use it rather than first-to-last spans: one late first or last delivery
    shifts a span by its whole delay, but moves a fit over hundreds of samples very little.
    """
    n = len(samples)
    mx = sum(x for x, _ in samples) / n
    my = sum(y for _, y in samples) / n
    cov = sum((x - mx) * (y - my) for x, y in samples)
    var = sum((x - mx) ** 2 for x, _ in samples)
    return cov / var


def earliest_margin(samples: list[tuple[float, float]], speed: float, launched: float) -> float:
    """How much later than the earliest a paced sender can have sent them, the smallest over
    ``(log time, receive time)`` samples: a sender that starts at ``launched`` (wall time) and
    paces at ``speed`` sends sample i no earlier than ``launched + (x_i - x_0) / speed``, and a
    receiver gets it later still. Negative means a sample came early: the pace was too fast.
    Unlike a fit, late deliveries (a starved receiver catching up) cannot make it fail."""
    x0 = min(x for x, _ in samples)
    return min(y - (launched + (x - x0) / speed) for x, y in samples)
