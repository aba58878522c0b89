"""The uavlink pytest plugin (entry point ``pytest11``: loaded in any project where uavlink
is installed). Fixtures (docs/testing.md):

- ``uavlink_vehicle``: one SITL vehicle (sysid 1, default airframe, ``--speed 1``) on
  fresh loopback ports, started for the test and stopped after it;
- ``uavlink_vehicle_factory``: ``factory(sysid=..., airframe=..., signing_key=...,
  speed=..., args=[...])`` starts more, or other, vehicles; all are stopped after the test,
  passed or failed;
- ``uavlink_session_vehicle``: one vehicle shared by every test of the session (suites that
  fly one vehicle through many checks, as ArduPilot's autotest does);
- ``uavlink_set_param``: ``uavlink_set_param(conn, name, value)`` sets a parameter and
  puts its old value back after the test;
- ``uavlink_swarm``: ``factory(scenario, seed=..., vehicles_per_process=..., external_agents=[...])`` starts a
  whole swarm held at t = 0 (:class:`uavlink.testing.Swarm`); stopped after the test, its
  log kept in the test's ``tmp_path``.

A vehicle whose process exits with an error while the test runs makes the test's teardown
report it, with the vehicle's stderr.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from uavlink.testing.autotest import get_param, set_param
from uavlink.testing.mavlink import connect
from uavlink.testing.swarm import Swarm
from uavlink.testing.vehicle import SitlVehicle

VehicleFactory = Callable[..., SitlVehicle]


@pytest.fixture
def uavlink_vehicle_factory() -> Iterator[VehicleFactory]:
    started: list[SitlVehicle] = []

    def factory(
        sysid: int = 1,
        *,
        airframe: str | None = None,
        signing_key: bytes | str | None = None,
        speed: float = 1.0,
        args: Sequence[str] = (),
    ) -> SitlVehicle:
        vehicle = SitlVehicle(
            sysid, airframe=airframe, signing_key=signing_key, speed=speed, args=args
        )
        # start() stops what it started before it raises: the test sees that error, and
        # the teardown only the vehicles the test got
        vehicle.start()
        started.append(vehicle)
        return vehicle

    yield factory
    failed = []
    for vehicle in started:
        status = vehicle.stop()  # (a vehicle that died meanwhile: its exit status)
        if status not in (0, None):
            failed.append(f"vehicle {vehicle.sysid} exited {status}:\n{vehicle.stderr()}")
    if failed:
        pytest.fail("\n".join(failed), pytrace=False)


@pytest.fixture
def uavlink_vehicle(uavlink_vehicle_factory: VehicleFactory) -> SitlVehicle:
    return uavlink_vehicle_factory()


@pytest.fixture(scope="session")
def uavlink_session_vehicle() -> Iterator[SitlVehicle]:
    vehicle = SitlVehicle(1).start()
    yield vehicle
    status = vehicle.stop()
    if status not in (0, None):
        pytest.fail(f"the session's vehicle exited {status}:\n{vehicle.stderr()}", pytrace=False)


@pytest.fixture
def uavlink_set_param() -> Iterator[Callable[..., float]]:
    restore: list[tuple[Any, str, float]] = []

    def set_one(conn: Any, name: str, value: float, **waits: float) -> float:
        old = get_param(conn, name, **waits)
        new = set_param(conn, name, value, **waits)
        restore.append((conn, name, old))
        return new

    yield set_one
    for conn, name, old in reversed(restore):
        if conn.port.fileno() >= 0:
            set_param(conn, name, old)
            continue
        # the test closed its connection: a new one to the same address puts it back
        scheme = "udpin" if getattr(conn, "udp_server", False) else "udpout"
        again = connect(f"{scheme}:{conn.address}")
        try:
            set_param(again, name, old)
        finally:
            again.close()


SwarmFactory = Callable[..., Swarm]


@pytest.fixture
def uavlink_swarm(tmp_path: Path) -> Iterator[SwarmFactory]:
    started: list[Swarm] = []

    def factory(
        scenario: str | Path,
        *,
        seed: int | None = None,
        vehicles_per_process: int | None = 1,
        external_agents: Sequence[int] = (),
        signing_key: bytes | str | None = None,
        gcs: Sequence[str] = (),
    ) -> Swarm:
        log = tmp_path / f"swarm-{len(started) + 1}.mcap"
        swarm = Swarm(
            scenario, seed=seed, vehicles_per_process=vehicles_per_process,
            external_agents=external_agents, log=log, signing_key=signing_key, gcs=gcs,
        )  # fmt: skip
        started.append(swarm)
        return swarm.start()

    yield factory
    for swarm in started:
        swarm.stop()
