"""The paper's law beside uavlink's (docs/paper-notes.md «The paper's law, side by side»):
the scenario key and ``--law``, the collision term's prediction, paper-fig6's obstacles."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uavlink.analysis.report import load_run
from uavlink.core.law import collision_position
from uavlink.core.laws import law_gains
from uavlink.engines.batch import BatchEngine, run_batch
from uavlink.scenario import ScenarioError, load_scenario, parse_scenario, with_law

REPO = Path(__file__).resolve().parents[2]
PAPER_NOTES = REPO / "docs" / "paper-notes.md"

# The bound on the collision term's prediction error during paper-fig3's first 10 s
# (paper-notes «Prediction»): moved by its own velocity, a sample was at most 5.8 m from
# where the neighbour is (off by the neighbour's acceleration over the 0.5 s delay, a τ²/2:
# 5-6 m for the airframe's 40-50 m/s²); by v_0, as before, 134 m (128 m at t = 1.2 s for
# UAV1's sample of UAV3); raw, 64 m. 10 m is above what the airframe allows and far below
# either old prediction.
PREDICTION_BOUND_M = 10.0


def test_law_is_a_scenario_key_checked_like_every_other() -> None:
    sc = load_scenario("paper-fig3")
    assert sc.gains.law == "uavlink"  # the project's law stays the default
    text = sc.text.replace("[gains]\n", '[gains]\nlaw = "paper"\n', 1)
    assert parse_scenario(text).gains.law == "paper"
    with pytest.raises(ScenarioError, match=r"gains\.law"):
        parse_scenario(sc.text.replace("[gains]\n", '[gains]\nlaw = "literal"\n', 1))
    with pytest.raises(ScenarioError, match=r"gains\.delay_compensation"):
        parse_scenario(sc.text.replace("[gains]\n", '[gains]\ndelay_compensation = "v"\n', 1))


def test_paper_law_resolves_to_the_printed_equations() -> None:
    """law = "paper": no prediction, no look-ahead, no limit, whatever the other keys say."""
    # with a limit set (the paper scenarios set none: docs/paper-notes.md «Limits»)
    gains = dataclasses.replace(load_scenario("paper-fig6").gains, accel_limit_mps2=40.0)
    paper = law_gains(dataclasses.replace(gains, law="paper"))
    assert (paper.compensation, paper.goal_lookahead_s, paper.accel_limit_mps2) == (0, 0.0, np.inf)
    ours = law_gains(gains)
    assert (ours.goal_lookahead_s, ours.accel_limit_mps2) == (10.0, 40.0)


@pytest.mark.parametrize("name", ["paper-fig3", "paper-fig6", "ring12-v-to-line"])
def test_with_law_rewrites_the_scenario_text_it_records(name: str) -> None:
    """--law changes the scenario's text, which the log records (verify re-reads it) and
    the swarm's children load: parsing it again gives the same law, and the rest unchanged."""
    sc = load_scenario(name)
    paper = with_law(sc, "paper")
    assert paper.gains.law == "paper"
    again = parse_scenario(paper.text, sc.source)
    assert again.gains == paper.gains
    for field in dataclasses.fields(sc):  # the rest as it was
        if field.name not in ("text", "gains"):
            np.testing.assert_equal(getattr(again, field.name), getattr(sc, field.name))
    back = with_law(paper, "uavlink")  # replaces the line it wrote
    assert parse_scenario(back.text).gains == sc.gains
    assert with_law(sc, "uavlink") is sc


def test_with_law_adds_a_gains_table_where_there_is_none() -> None:
    text = re.sub(r"\[gains\][^\[]*", "", load_scenario("paper-fig3").text)
    sc = parse_scenario(text, "x.toml")
    assert parse_scenario(with_law(sc, "paper").text).gains.law == "paper"
    with pytest.raises(ScenarioError, match="law must be one of"):
        with_law(sc, "literal")


def _prediction_errors(compensation: str, seconds: float = 10.0) -> np.ndarray:
    """paper-fig3's first ``seconds`` with ``delay_compensation``: per tick, the largest
    distance between where Eq. 21 puts a neighbour (:func:`collision_position`, which the
    law calls) and where the neighbour is."""
    sc = load_scenario("paper-fig3")
    sc = sc.replace(gains=dataclasses.replace(sc.gains, delay_compensation=compensation))
    engine = BatchEngine(sc)
    gains = law_gains(sc.gains)
    worst = []
    for _ in range(round(seconds / sc.control_period_s)):
        true_p = engine.state[:, :3].copy()
        engine.advance(1)
        s = engine._samples  # the samples the compiled law was given this tick
        predicted = np.array(  # by the law's own function (the compiled tick calls it)
            [collision_position(s.pv, s.age_s, e, gains, sc.v0_mps) for e in range(len(s.age_s))]
        )
        error = np.linalg.norm(predicted - true_p[engine.sender], axis=1)
        worst.append(float(np.where(s.collision > 0, error, 0.0).max()))
    return np.array(worst)


def test_collision_term_sees_each_neighbour_within_a_few_metres_of_where_it_is() -> None:
    """Eq. 21's neighbour positions during paper-fig3's first 10 s, the initial states in
    use until the first samples are due at t = 0.5 s (paper-notes «Before the first
    sample»): within PREDICTION_BOUND_M of the truth (the audit found 128 m at t = 1.2 s
    with the samples moved by v_0)."""
    errors = _prediction_errors(load_scenario("paper-fig3").gains.delay_compensation)
    assert errors[0] == 0.0  # the initial state itself, at age 0
    assert errors[1:].min() > 0.0  # moved on by its age from then on
    assert errors.max() < PREDICTION_BOUND_M
    assert _prediction_errors("none").max() > PREDICTION_BOUND_M  # the bound can fail


def _documented_rows() -> dict[tuple[str, str], list[str]]:
    """The side-by-side table of paper-notes: (scenario, law) → its cells."""
    rows = {}
    for line in PAPER_NOTES.read_text("utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 9 and cells[0].startswith("`paper-fig"):
            rows[cells[0].strip("`"), cells[1]] = cells[2:]
    return rows


def test_uavlink_run_law_paper_reports_what_the_docs_say(tmp_path: Path) -> None:
    """`uavlink run paper-fig3 --law paper --engine batch` (the issue's acceptance): its
    report is the paper-notes table's row, to the digits the table shows."""
    log = tmp_path / "paper.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--law", "paper", "--engine",
         "batch", "--log", str(log), "--json", "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)["report"]
    tracking, shape, pairs, closest, clearance, saturation, _settle = _documented_rows()[
        "paper-fig3", "paper"
    ]
    final = report["final"]
    assert f"{final['tracking_error_m']:.2f}" == tracking
    assert f"{final['shape_error_m']:.2f}" == shape
    assert " ".join(f"{k}: {v:.1f}" for k, v in final["pair_distance_m"].items()) == pairs
    assert f"{report['min_separation_m']:.1f}" == closest
    assert clearance == "-" and report["min_obstacle_clearance_m"] is None
    assert f"{100 * report['saturation_fraction']:.1f} %" == saturation
    assert 'law = "paper"' in load_run(log).metadata["scenario_text"]  # the log says which law


def _clearances(log: Path) -> np.ndarray:
    """Each obstacle's smallest clearance over the run, in the scenario's order."""
    run = load_run(log)
    return np.array(
        [(np.linalg.norm(run.p - c[None, None, :], axis=2) - r).min() for c, r in run.obstacles]
    )


@pytest.mark.slow
def test_paper_fig6_meets_the_obstacles_on_its_path_and_clears_every_one(fig6_log: Path) -> None:
    """Along paper-fig6's reference obstacles 1, 2 and 4 come within the field's influence
    (clearance below ρ0 = 300 m), and the formation stays outside every one. Obstacle 3,
    where the vehicles start, is met only on the seeds whose headings turn the climb-out
    toward it (paper-notes, "The paper's simulations"): not on seed 1."""
    clearance = _clearances(fig6_log)
    rho0 = load_scenario("paper-fig6").gains.rho0_m
    assert (clearance > 0.0).all()
    assert (clearance[[0, 1, 3]] < rho0).all()
    assert clearance[2] > rho0


@pytest.mark.slow
def test_paper_fig6_without_the_obstacle_term_hits_obstacles_1_and_4(tmp_path: Path) -> None:
    """Switch Eq. 14 off and the formation flies into obstacles 1 and 4, and still passes
    within ρ0 of 2: what the field turns away from is really in the way."""
    sc = load_scenario("paper-fig6")
    sc = sc.replace(gains=dataclasses.replace(sc.gains, obstacles_enabled=False))
    log = tmp_path / "no-obstacle-term.mcap"
    run_batch(sc, str(log), mavlink=False)  # (its states only)
    clearance = _clearances(log)
    assert clearance[0] < 0.0 and clearance[3] < 0.0
    assert clearance[1] < sc.gains.rho0_m
