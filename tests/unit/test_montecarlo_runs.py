"""paper-notes «Defaults by evidence» against fresh runs: the Monte Carlo table's default
rows, and the first seeds of each scenario flown again by bench/montecarlo.py's own
functions."""

from __future__ import annotations

import sys
from multiprocessing import get_context
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
NOTES = REPO / "docs" / "paper-notes.md"
sys.path.insert(0, str(REPO / "bench"))

pytestmark = [pytest.mark.long, pytest.mark.timeout(1800)]

SEEDS = range(1, 21)  # the first 20 of the documented 200


def _documented_defaults() -> dict[str, tuple[int, float, list[int]]]:
    """scenario → (runs, success %, the failed seeds the notes name) of the default rows."""
    rows: dict[str, tuple[int, float, list[int]]] = {}
    lines = NOTES.read_text("utf-8").split("## Defaults by evidence", 1)[1].splitlines()
    for line in lines:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 10 and cells[1] == "default" and cells[0].startswith("`paper-fig"):
            rows.setdefault(cells[0].strip("`"), (int(cells[2]), float(cells[3][:-2]), []))
        if line.startswith("Failed seeds, "):
            name, seeds = line.removeprefix("Failed seeds, ").split(":", 1)
            runs, success, _ = rows[name.strip("` ")]
            rows[name.strip("` ")] = (
                runs,
                success,
                [int(s) for s in seeds.split(",") if s.strip()],
            )
    return rows


def test_the_documented_defaults_succeed_on_their_first_seeds_again() -> None:
    """Each scenario's default row is 200 runs at ≥ 99 %, and its first 20 seeds, flown
    afresh, succeed exactly where the notes say (none of the seeds they name as failed)."""
    import montecarlo

    documented = _documented_defaults()
    assert set(documented) == set(montecarlo.SCENARIOS)
    jobs = [(name, "default", seed) for name in montecarlo.SCENARIOS for seed in SEEDS]
    with get_context("spawn").Pool(2) as pool:
        rows = pool.map(montecarlo.fly, jobs)
    for name, (runs, success, failed) in documented.items():
        assert runs >= 200 and success >= 99.0, name
        fresh = {r["seed"]: montecarlo._success(r) for r in rows if r["scenario"] == name}
        assert [s for s, ok in fresh.items() if not ok] == [s for s in failed if s in SEEDS]
