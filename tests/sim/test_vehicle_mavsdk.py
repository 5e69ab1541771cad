"""Unmodified MAVSDK 4.x flies the simulated vehicle over real UDP."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from typing import TypeVar

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.sim.conftest import SimLink

pytestmark = pytest.mark.slow
T = TypeVar("T")


async def first(stream: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """The first item of a telemetry stream for which pred holds; fails after timeout_s."""

    async def scan() -> T:
        async for item in stream:
            if pred(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(scan(), timeout_s)


async def connect(m: Mavsdk, url: str):  # returns MAVSDK's System
    await m.add_any_connection(url)
    drone = await m.first_autopilot(timeout_s=10.0)
    assert drone is not None, "MAVSDK never saw the simulated autopilot"
    return drone


def config() -> Configuration:
    return Configuration.create_with_component_type(ComponentType.GROUND_STATION)


async def _fly(link: SimLink) -> None:
    async with Mavsdk(config()) as m:
        drone = await connect(m, link.gcs_url)
        tel, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        await first(
            tel.subscribe_health(),
            lambda h: h.is_armable and h.is_local_position_ok and h.is_home_position_ok,
            10.0,
        )
        await action.arm()
        await action.takeoff()
        await first(tel.subscribe_in_air(), bool, 5.0)
        await first(tel.subscribe_position_velocity_ned(), lambda p: p.position.down_m < -1.8, 8.0)
        await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 5.0)

        # Yaw rate turns the vehicle to face east.
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 40.0))
        await offboard.start()
        await first(tel.subscribe_attitude_euler(), lambda a: 80.0 < a.yaw_deg < 100.0, 5.0)
        await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        assert link.vehicle.state().mode == "OFFBOARD"

        # Body forward flies along the heading (east), not north.
        start = (await tel.position_velocity_ned()).position
        await offboard.set_velocity_body(VelocityBodyYawspeed(2.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.5)
        moved = (await tel.position_velocity_ned()).position
        d_north, d_east = moved.north_m - start.north_m, moved.east_m - start.east_m
        assert d_east > 1.5, (d_north, d_east)
        assert abs(d_north) < 0.3 * d_east, (d_north, d_east)

        # NED velocity flies north whatever the heading; yaw goes to the commanded angle.
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        vel = await first(tel.subscribe_velocity_ned(), lambda v: v.north_m_s > 1.5, 4.0)
        assert abs(vel.east_m_s) < 0.5
        await first(tel.subscribe_attitude_euler(), lambda a: abs(a.yaw_deg) < 10.0, 5.0)

        await offboard.stop()
        await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.HOLD, 3.0)
        await first(tel.subscribe_velocity_ned(), lambda v: math.hypot(v.north_m_s, v.east_m_s) < 0.3, 5.0)

        await action.land()
        await first(tel.subscribe_in_air(), lambda a: not a, 10.0)
        await first(tel.subscribe_armed(), lambda a: not a, 5.0)


def test_mavsdk_flies_offboard_velocity_and_lands(sim_vehicle: SimLink) -> None:
    asyncio.run(_fly(sim_vehicle))
    texts = [text for _, text in sim_vehicle.vehicle.events]
    assert any("OFFBOARD -> HOLD" in t for t in texts)
    assert texts[-1] == "auto-disarmed after landing"


async def _params_and_telemetry(link: SimLink) -> None:
    async with Mavsdk(config()) as m:
        drone = await connect(m, link.gcs_url)
        tel, action = TelemetryAsync(drone), ActionAsync(drone)
        await action.set_takeoff_altitude(3.5)
        assert await action.get_takeoff_altitude() == pytest.approx(3.5)
        assert link.vehicle.params["MIS_TAKEOFF_ALT"] == pytest.approx(3.5)
        home = await first(tel.subscribe_home(), lambda h: h.latitude_deg != 0.0, 5.0)
        assert home.latitude_deg == pytest.approx(link.vehicle.home[0], abs=1e-6)
        battery = await first(tel.subscribe_battery(), lambda b: b.voltage_v > 0.0, 5.0)
        assert 14.0 < battery.voltage_v < 16.9
        assert battery.remaining_percent > 90.0
        gps = await first(tel.subscribe_gps_info(), lambda g: g.num_satellites > 0, 5.0)
        assert gps.num_satellites >= 6
        mode = await first(tel.subscribe_flight_mode(), lambda f: f != FlightMode.UNKNOWN, 3.0)
        assert mode == FlightMode.HOLD


def test_mavsdk_params_and_telemetry(sim_vehicle: SimLink) -> None:
    asyncio.run(_params_and_telemetry(sim_vehicle))
