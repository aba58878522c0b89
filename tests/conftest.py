"""Shared fixtures: bundled scenario logs flown once per session, a loopback Zenoh router;
and the unit / protocol / integration marker of each test, from its folder."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.engines.batch import run_batch
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario


def _batch_log(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """Bundled scenario ``name`` flown to the end by the batch engine, as `uavlink run` does."""
    path = tmp_path_factory.mktemp(name.removeprefix("paper-")) / f"{name}.mcap"
    run_batch(load_scenario(name), str(path))
    return path


@pytest.fixture(scope="session")
def fig3_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _batch_log(tmp_path_factory, "paper-fig3")


@pytest.fixture(scope="session")
def fig3_report(fig3_log: Path) -> dict:
    return compute_report(load_run(fig3_log))


@pytest.fixture(scope="session")
def fig6_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _batch_log(tmp_path_factory, "paper-fig6")


@pytest.fixture(scope="session")
def fig6_report(fig6_log: Path) -> dict:
    return compute_report(load_run(fig6_log))


@pytest.fixture(scope="session")
def fig3_tvd_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper-fig3-tvd (time-varying delay, docs/delay.md) by the batch engine."""
    return _batch_log(tmp_path_factory, "paper-fig3-tvd")


@pytest.fixture(scope="session")
def fig3_tvd_report(fig3_tvd_log: Path) -> dict:
    return compute_report(load_run(fig3_tvd_log))


@pytest.fixture(scope="session")
def fig6_tvd_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper-fig6-tvd (time-varying delay, docs/delay.md) by the batch engine."""
    return _batch_log(tmp_path_factory, "paper-fig6-tvd")


@pytest.fixture(scope="session")
def fig6_tvd_report(fig6_tvd_log: Path) -> dict:
    return compute_report(load_run(fig6_tvd_log))


@pytest.fixture
def router() -> Iterator[str]:
    """A Zenoh router listening on a free loopback port (no scouting); its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(
        zenoh_config(ZenohOptions(swarm="router", mode="router", listen=(endpoint,)))
    )
    yield endpoint
    session.close()


_KINDS = ("unit", "protocol", "integration")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark each test with the kind its folder names (``pytest -m unit`` runs tests/unit/)."""
    for item in items:
        folder = item.path.parent.name
        if folder in _KINDS:
            item.add_marker(getattr(pytest.mark, folder))
