"""Shared fixtures: bundled scenario logs flown once per session, temporary log paths."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavlink.batch import run_batch
from uavlink.report import compute_report, load_run
from uavlink.scenario import load_scenario


@pytest.fixture(scope="session")
def fig3_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper-fig3 flown to the end by the batch engine, as `uavlink run` does."""
    path = tmp_path_factory.mktemp("fig3") / "paper-fig3.mcap"
    run_batch(load_scenario("paper-fig3"), str(path))
    return path


@pytest.fixture(scope="session")
def fig3_report(fig3_log: Path) -> dict:
    return compute_report(load_run(fig3_log))


@pytest.fixture(scope="session")
def fig6_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fig6") / "paper-fig6.mcap"
    run_batch(load_scenario("paper-fig6"), str(path))
    return path


@pytest.fixture(scope="session")
def fig6_report(fig6_log: Path) -> dict:
    return compute_report(load_run(fig6_log))
