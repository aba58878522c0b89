"""paper-notes «Defaults by evidence» against fresh runs: the Monte Carlo table's default
rows, and the first seeds of each scenario flown again by bench/montecarlo.py's own
functions."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
NOTES = REPO / "docs" / "paper-notes.md"
sys.path.insert(0, str(REPO / "bench"))

pytestmark = [pytest.mark.long, pytest.mark.timeout(900)]

SEEDS = range(1, 21)  # the first 20 of the documented 200


def _documented_defaults() -> dict[str, tuple[int, float]]:
    """scenario → (runs, success %) of the notes' default rows (the 200-seed table first)."""
    rows: dict[str, tuple[int, float]] = {}
    lines = NOTES.read_text("utf-8").split("## Defaults by evidence", 1)[1].splitlines()
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 10 and cells[1] == "default" and cells[0].startswith("`paper-fig"):
            rows.setdefault(cells[0].strip("`"), (int(cells[2]), float(cells[3][:-2])))
    return rows


def test_the_documented_defaults_succeed_on_their_first_seeds_again() -> None:
    """Each scenario's default row is 200 runs at ≥ 99 %, and its first 20 seeds, flown
    afresh, all succeed where the row says every run does."""
    import montecarlo

    documented = _documented_defaults()
    assert set(documented) == set(montecarlo.SCENARIOS)
    jobs = [(name, "default", seed) for name in montecarlo.SCENARIOS for seed in SEEDS]
    # In this process, one run after another (about a second each): a pool of spawned
    # workers, each with numba's threads on the same two cores, was many times slower and
    # its time depended on how the machine scheduled them.
    rows = [montecarlo.fly(job) for job in jobs]
    for name, (runs, success) in documented.items():
        assert runs >= 200 and success >= 99.0, name
        failed = [r["seed"] for r in rows if r["scenario"] == name and not montecarlo._success(r)]
        assert failed == [] if success == 100.0 else len(failed) <= 1, (name, failed)
