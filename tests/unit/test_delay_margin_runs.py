"""The delay margin against flown runs, and docs/delay.md's delay tables against fresh
runs and fresh margins: what the linearisation predicts is what the batch engine does,
and the docs say what both give today."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uavlink.analysis.margin import scenario_margin
from uavlink.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
DELAY_DOC = REPO / "docs" / "delay.md"
sys.path.insert(0, str(REPO / "bench"))

# whole runs and margin scans: minutes on an idle machine, far more on a loaded one
pytestmark = [pytest.mark.long, pytest.mark.timeout(3600)]


def _doc_table(first_cell: str) -> list[list[str]]:
    """The rows of the docs/delay.md table whose header starts with ``first_cell``."""
    rows, inside = [], False
    for line in DELAY_DOC.read_text("utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0] == first_cell:
            inside = True
            continue
        if inside and line.startswith("|"):
            if not set(cells[0]) <= {"-", " "}:
                rows.append(cells)
        elif inside:
            break
    assert rows, f"no table starting with {first_cell!r} in docs/delay.md"
    return rows


def _same(documented: str, value: float | None) -> bool:
    """A figure as the docs print it (two significant digits) against a fresh one; below a
    micrometre only the order of magnitude, which is rounding noise's."""
    if value is None or documented == "-":
        return documented == "-" and value is None
    if value < 1e-6:
        return float(documented) < 1e-6 and abs(math.log10(float(documented) / value)) < 1.0
    return documented == f"{value:.2g}"


def test_the_batch_engine_converges_below_the_margin_and_not_above_it() -> None:
    """paper-fig3 with Eq. 21's ``v_j · age`` prediction for any age (the rule whose τ* is
    finite; the default's is beyond the scan, docs/delay.md): converged at 0.9 τ*, not at
    1.1 τ* (the verdict of the constant-delay sweep, over the last 20 s of the run)."""
    from delay_region import fly

    base = load_scenario("paper-fig3")
    sc = base.replace(gains=dataclasses.replace(base.gains, prediction_horizon_s=math.inf))
    margin = min(
        (scenario_margin(sc, f, tau_max=2.0, step=0.1) for f in sc.formations),
        key=lambda m: m.tau_s,
    )
    assert 0.5 < margin.tau_s < 2.0
    verdicts = {}
    for factor in (0.9, 1.1):
        flown = sc.replace(delay=dataclasses.replace(sc.delay, tau_s=factor * margin.tau_s))
        verdicts[factor] = fly(flown)["verdict"]
    assert verdicts[0.9] == "converged"
    assert verdicts[1.1] != "converged"


def test_the_documented_margins_are_todays(tmp_path: Path) -> None:
    """docs/delay.md's τ* table is what bench/delay_margin.py computes now (the documented
    command, on one BLAS thread as the script sets)."""
    out = tmp_path / "margin.json"
    rows = _doc_table("scenario")
    horizons = sorted(
        {r[3] for r in rows if r[1] == "uavlink" and r[2] == "reference"} - {"0.50"},
        key=lambda h: -math.inf if h == "∞" else float(h),
    )
    arg = ",".join("inf" if h == "∞" else h for h in horizons)
    done = subprocess.run(
        [sys.executable, "bench/delay_margin.py", "--horizons", arg, "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=1800,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    printed = [line for line in done.stdout.splitlines() if line.startswith("| `")]
    documented = [
        line
        for line in DELAY_DOC.read_text("utf-8").splitlines()
        if line.startswith("| `paper-fig") and line.count("|") == 9
    ]
    assert sorted(printed) == sorted(documented)
    assert json.loads(out.read_text())["results"]


def test_the_documented_sweep_is_todays() -> None:
    """docs/delay.md's constant-delay table, each row flown afresh (bench/delay_sweep.py's
    own function): the same verdict and the same two significant digits."""
    from delay_sweep import sweep_row

    rows = _doc_table("case")
    assert len(rows) >= 10
    for case, tau, shape, tracking, verdict in rows:
        fresh = sweep_row(case, float(tau))
        assert fresh["verdict"] == verdict, (case, tau, fresh)
        assert _same(shape, fresh["max_shape_error_m"]), (case, tau, fresh)
        assert _same(tracking, fresh["max_tracking_error_m"]), (case, tau, fresh)


def test_the_documented_predictor_comparison_is_todays() -> None:
    """docs/delay.md's table of prediction horizons, each row flown afresh
    (bench/delay_predictors.py's own functions, printed as the script prints them)."""
    from delay_predictors import candidate, markdown

    rows = _doc_table("horizon H (s)")
    assert [r[0] for r in rows] == ["∞", "1", "0.5", "0"]
    for row in rows:
        horizon = math.inf if row[0] == "∞" else float(row[0])
        assert markdown(candidate(horizon)) == "| " + " | ".join(row) + " |"
