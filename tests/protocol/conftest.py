"""Fixtures of the protocol tests (tests/protocol/): real Zenoh sessions on the test
router (tests/conftest.py's ``router``)."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from uavlink.bus.session import ZenohOptions, zenoh_config


@pytest.fixture
def sessions(router: str) -> Iterator[tuple[Any, Any, str]]:
    """Two client sessions on the router (one side's and the other's, e.g. a clock's and
    a participant's) and a swarm name of this test's own."""
    swarm = f"t-{uuid.uuid4().hex[:8]}"
    opened = [
        zenoh.open(zenoh_config(ZenohOptions(swarm=swarm, mode="client", connect=(router,))))
        for _ in range(2)
    ]
    yield opened[0], opened[1], swarm
    for session in opened:
        session.close()
