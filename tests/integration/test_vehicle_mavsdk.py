"""An unchanged third-party client: MAVSDK-Python (the native ``mavsdk`` >= 4 binding) discovers
the vehicle, streams position and attitude, lists parameters and flies it in Offboard."""

from __future__ import annotations

import asyncio
import math

import pytest
from vehicle_helpers import running_vehicle

from uavlink.process.ports import free_udp_port

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk is not installed (pip install mavsdk)")
pytest.importorskip("mavsdk.asyncio", reason="needs the native mavsdk >= 4 binding")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


async def _first(gen):  # type: ignore[no-untyped-def]
    async for item in gen:
        await gen.aclose()
        return item
    return None


async def _fly(push_port: int) -> dict[str, object]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import Attitude
    from mavsdk.plugins.telemetry import FlightMode

    async def mode() -> str:
        value = await asyncio.wait_for(_first(telemetry.subscribe_flight_mode()), 10)
        return FlightMode(int(value)).name

    seen: dict[str, object] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{push_port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK did not discover the vehicle"
        seen["sysid"] = await system.get_system_id()
        telemetry = TelemetryAsync(system)
        seen["position"] = await asyncio.wait_for(_first(telemetry.subscribe_position()), 10)
        seen["attitude"] = await asyncio.wait_for(_first(telemetry.subscribe_attitude_euler()), 10)
        seen["mode_before"] = await mode()
        params = await ParamAsync(system).get_all_params()
        seen["params"] = {p.name: p.value for p in params.float_params}

        offboard = OffboardAsync(system)
        await offboard.set_attitude(Attitude(30.0, 2.0, 0.0, 0.4))
        await offboard.start()
        yaws = []
        for _ in range(30):  # ~3 s wall at 20 Hz setpoints (MAVSDK keeps sending them)
            await asyncio.sleep(0.1)
            att = await asyncio.wait_for(_first(telemetry.subscribe_attitude_euler()), 5)
            yaws.append(att.yaw_deg)
        seen["mode_offboard"] = await mode()
        seen["roll_offboard"] = att.roll_deg
        seen["yaw_change"] = yaws[-1] - yaws[0]
        await offboard.stop()
        await asyncio.sleep(0.5)
        seen["mode_after"] = await mode()
    return seen


def test_mavsdk_discovers_streams_lists_and_flies_offboard() -> None:
    port, push = free_udp_port(), free_udp_port()
    with running_vehicle(
        "--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--out", f"udp:127.0.0.1:{push}"
    ):
        seen = asyncio.run(asyncio.wait_for(_fly(push), 90))
    print(seen)
    assert seen["sysid"] == 1
    position = seen["position"]
    assert position.absolute_altitude_m == pytest.approx(3000.0, abs=50.0)  # type: ignore[attr-defined]
    assert math.isfinite(seen["attitude"].pitch_deg)  # type: ignore[attr-defined]
    params = seen["params"]
    assert isinstance(params, dict)
    assert params["AF_MASS_KG"] == pytest.approx(500.0)
    assert len(params) >= 25
    assert seen["mode_before"] == "POSCTL"  # CRUISE is reported as PX4 POSCTL
    assert seen["mode_offboard"] == "OFFBOARD"
    assert seen["roll_offboard"] == pytest.approx(30.0, abs=3.0)
    assert seen["yaw_change"] > 3.0  # a right turn
    assert seen["mode_after"] != "OFFBOARD"


async def _velocity_flight(push_port: int, north: float, east: float) -> dict[str, object]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import VelocityNedYaw

    seen: dict[str, object] = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{push_port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK did not discover the vehicle"
        telemetry = TelemetryAsync(system)
        seen["gps_info"] = await asyncio.wait_for(_first(telemetry.subscribe_gps_info()), 10)
        seen["battery"] = await asyncio.wait_for(_first(telemetry.subscribe_battery()), 10)
        offboard = OffboardAsync(system)
        yaw = math.degrees(math.atan2(east, north))
        await offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, yaw))
        await offboard.start()
        start = await asyncio.wait_for(_first(telemetry.subscribe_raw_gps()), 10)
        raw = start
        while raw.timestamp_us - start.timestamp_us < 15_000_000:  # 15 s of simulation time
            await offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, yaw))
            raw = await asyncio.wait_for(_first(telemetry.subscribe_raw_gps()), 10)
        seen["raw_gps"] = raw
        seen["mode"] = await asyncio.wait_for(_first(telemetry.subscribe_flight_mode()), 10)
        await offboard.stop()
    return seen


def test_mavsdk_set_velocity_ned_flies_the_heading_and_speed_and_sees_gps_and_battery() -> None:
    from mavsdk.plugins.telemetry import FixType, FlightMode

    heading, speed = 120.0, 130.0  # from the start's 0° at 120 m/s: a 120° turn
    north, east = speed * math.cos(math.radians(heading)), speed * math.sin(math.radians(heading))
    port, push = free_udp_port(), free_udp_port()
    with running_vehicle(
        "--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--out", f"udp:127.0.0.1:{push}",
        "--speed", "2",
    ):  # fmt: skip
        seen = asyncio.run(asyncio.wait_for(_velocity_flight(push, north, east), 90))
    print(seen)
    gps = seen["gps_info"]
    assert gps.fix_type == FixType.FIX_3D and gps.num_satellites >= 6  # type: ignore[attr-defined]
    battery = seen["battery"]
    assert 90.0 < battery.remaining_percent <= 100.0  # type: ignore[attr-defined]
    # MAVSDK hands the millivolts on as a float32: a full 50.4 V reads 50.400001525878906
    assert 45.0 < battery.voltage_v <= 50.4 + 1e-5  # type: ignore[attr-defined]
    assert FlightMode(int(seen["mode"])).name == "OFFBOARD"  # type: ignore[call-overload]
    raw = seen["raw_gps"]
    assert abs((raw.cog_deg - heading + 180.0) % 360.0 - 180.0) < 2.0  # type: ignore[attr-defined]
    assert raw.velocity_m_s == pytest.approx(speed, abs=1.0)  # type: ignore[attr-defined]
