"""The vehicle's MAVLink 2 surface, sans-IO (docs/reference/mavlink.md).

The vehicle's side: the endpoint (:mod:`~uavlink.mavlink.endpoint`) with its mode and
arming tables (:mod:`~uavlink.mavlink.states`), parameters (:mod:`~uavlink.mavlink.params`),
command and service handlers (:mod:`~uavlink.mavlink.commands`,
:mod:`~uavlink.mavlink.services`), setpoint intake (:mod:`~uavlink.mavlink.setpoints`),
events and counters (:mod:`~uavlink.mavlink.events`) and telemetry
(:mod:`~uavlink.mavlink.telemetry`). The client's side: :mod:`~uavlink.mavlink.client`.
Both over :mod:`~uavlink.mavlink.wire`.

Nothing here owns a socket, a thread or a clock: the vehicle and agent processes feed
datagrams and times in and send what comes out.
"""
