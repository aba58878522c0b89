"""Test your own MAVLink and Zenoh software against uavlink (docs/testing.md).

The pytest plugin (:mod:`uavlink.testing.plugin`, installed with uavlink under the
``pytest11`` entry point) gives the fixtures ``uavlink_vehicle`` and
``uavlink_vehicle_factory``; this package holds what they are made of, for use without
pytest too:

- :class:`SitlVehicle`: one ``uavlink vehicle`` process on fresh loopback ports, with the
  addresses a client needs (``connection`` for pymavlink, ``mavsdk_address`` for MAVSDK),
  stopped by its process id;
- :func:`connect`: a pymavlink connection that has heard the vehicle;
- :func:`wait_for_message`: the first message of a type matching a condition within a
  budget of *simulation* time (the vehicle's ``time_boot_ms``), whatever ``--speed``;
- :func:`read_channel`: a log's channel (``state``, ``control``, …) as typed records.
"""

from uavlink.testing.logs import read_channel
from uavlink.testing.mavlink import MessageTimeoutError, connect, wait_for_message
from uavlink.testing.vehicle import SitlVehicle, VehicleStartError

__all__ = [
    "MessageTimeoutError",
    "SitlVehicle",
    "VehicleStartError",
    "connect",
    "read_channel",
    "wait_for_message",
]
