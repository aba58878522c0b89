"""The uavlink pytest plugin (entry point ``pytest11``: loaded in any project where uavlink
is installed). Fixtures (docs/testing.md):

- ``uavlink_vehicle``: one SITL vehicle (sysid 1, default airframe, ``--speed 1``) on
  fresh loopback ports, started for the test and stopped after it;
- ``uavlink_vehicle_factory``: ``factory(sysid=..., airframe=..., signing_key=...,
  speed=..., args=[...])`` starts more, or other, vehicles; all are stopped after the test,
  passed or failed.

A vehicle whose process exits with an error while the test runs makes the test's teardown
report it, with the vehicle's stderr.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import pytest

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
        crashed = not vehicle.running() and vehicle.proc is not None and vehicle.proc.returncode
        status = vehicle.stop()
        if crashed or status not in (0, None):
            failed.append(f"vehicle {vehicle.sysid} exited {status}:\n{vehicle.stderr()}")
    if failed:
        pytest.fail("\n".join(failed), pytrace=False)


@pytest.fixture
def uavlink_vehicle(uavlink_vehicle_factory: VehicleFactory) -> SitlVehicle:
    return uavlink_vehicle_factory()
