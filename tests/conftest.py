"""Shared fixtures: bundled scenario logs flown once per session, a loopback Zenoh router;
and the unit / protocol / integration marker of each test, from its folder."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from log_helpers import BatchLogs

from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.process.ports import free_tcp_port


@pytest.fixture(scope="session")
def batch_logs(tmp_path_factory: pytest.TempPathFactory) -> BatchLogs:
    """Scenarios flown by the batch engine, each once per session, and their reports."""
    return BatchLogs(tmp_path_factory)


def _bundled(kind: str, fixture_name: str, scenario: str) -> Any:
    """A session fixture: ``batch_logs.<kind>(scenario)`` under the name ``fixture_name``."""

    @pytest.fixture(scope="session", name=fixture_name)
    def fixture(batch_logs: BatchLogs) -> Any:
        if kind == "log":  # (the whole runs without MAVLink: its frames triple the log's
            return batch_logs.log(scenario, mavlink=False)  # bytes; short logs have them)
        return getattr(batch_logs, kind)(scenario)

    fixture.__doc__ = f"{scenario} flown to the end by the batch engine: its {kind}."
    return fixture


# fig3_log, fig3_report, fig6_log, …: the bundled paper scenarios (docs/delay.md for -tvd)
for _short, _name in (
    ("fig3", "paper-fig3"),
    ("fig6", "paper-fig6"),
    ("fig3_tvd", "paper-fig3-tvd"),
    ("fig6_tvd", "paper-fig6-tvd"),
):
    globals()[f"{_short}_log"] = _bundled("log", f"{_short}_log", _name)
    globals()[f"{_short}_report"] = _bundled("report", f"{_short}_report", _name)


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
