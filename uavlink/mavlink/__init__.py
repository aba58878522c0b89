"""The vehicle's MAVLink 2 surface, sans-IO: the endpoint, its mode and arming states,
parameters, command handlers and telemetry (docs/reference/mavlink.md).

Nothing here owns a socket or a clock: the vehicle process feeds datagrams in and sends
what comes out.
"""
