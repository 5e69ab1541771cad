"""The flight stack through real MAVSDK over real UDP against the simulated PX4 vehicle.

One vehicle flies the whole module in order: connect and telemetry, raw offboard (body, NED, yaw rate),
then the offboard session's safety (clamps, watchdog, geofence, takeover by another GCS, STOP), an oracle
follow, and finally land and disarm.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink import mavutil

from mavudp.link import free_udp_port
from server.flight.geofence import Geofence
from server.flight.offboard import Limits, OffboardSession, SessionState
from server.flight.servo import Servo
from server.flight.types import FlightError, NedVelocityCommand, PositionNed, VelocityCommand
from server.flight.vehicle import MavsdkVehicle
from tests.flight.conftest import Flight
from tests.flight.oracle import oracle_follow

pytestmark = pytest.mark.slow


def speed_xy(sim: Any) -> float:
    v = sim.state().velocity_ned_m_s
    return math.hypot(v[0], v[1])


async def feed(session: OffboardSession, cmd: VelocityCommand, duration_s: float, hz: float = 30.0) -> None:
    """Submit cmd with fresh stamps, like a vision pipeline at hz."""
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        session.submit(cmd, stamp=time.monotonic())
        await asyncio.sleep(1.0 / hz)


async def sample(
    sim: Any, duration_s: float, fn: Callable[[Any], float], hz: float = 50.0
) -> list[tuple[float, float]]:
    out, t0 = [], time.monotonic()
    while (t := time.monotonic() - t0) < duration_s:
        out.append((t, fn(sim.state())))
        await asyncio.sleep(1.0 / hz)
    return out


def engaged_session(flight: Flight, **kw: Any) -> OffboardSession:
    flight.airborne()
    session = OffboardSession(flight.vehicle, kw.pop("limits", Limits()), **kw)
    flight.run(session.engage())
    flight.wait_for(lambda t: t.flight_mode == "OFFBOARD", 3.0, "OFFBOARD")
    return session


def test_connect_telemetry_health_arm_takeoff(flight: Flight) -> None:
    # Health comes through MAVSDK's telemetry and the link's liveness from the 1 Hz heartbeats: the first
    # may arrive up to a heartbeat before the second (seen once on CI), so the test waits for both.
    tel = flight.wait_for(lambda t: t.health_ok and t.connected, 15.0, "health ok on a live link")
    with pytest.raises(FlightError, match="offboard start refused: NO_SETPOINT_SET"):
        flight.run(flight.vehicle.start_offboard())  # MAVSDK's own error, as our FlightError
    assert tel.heartbeat_age_s < 3.0
    assert tel.gps_fix.startswith("FIX_3D")
    assert tel.gps_satellites > 5
    assert tel.battery_pct is not None
    assert tel.battery_pct > 50.0
    tel = flight.airborne(3.0)
    assert tel.armed
    assert tel.in_air
    assert tel.relative_alt_m == pytest.approx(-tel.position_ned.down_m, abs=0.3)
    assert abs(tel.position_ned.down_m - flight.sim.state().position_ned_m[2]) < 0.3


def test_raw_offboard_velocity_body_ned_and_yaw_rate(flight: Flight) -> None:
    v, sim = flight.vehicle, flight.sim
    flight.airborne()

    async def fly() -> None:
        await v.set_velocity_body(VelocityCommand(yawspeed_deg_s=40.0))
        await v.start_offboard()
        await asyncio.sleep(1.5)
        assert sim.state().yaw_rate_deg_s == pytest.approx(40.0, abs=8.0)
        yaw = sim.state().yaw_deg
        await v.set_velocity_body(VelocityCommand(forward_m_s=1.5))
        await asyncio.sleep(1.5)
        vn, ve, _ = sim.state().velocity_ned_m_s
        assert math.degrees(math.atan2(ve, vn)) == pytest.approx(yaw, abs=12.0)  # along the heading
        await v.set_velocity_ned(NedVelocityCommand(north_m_s=0.0, east_m_s=-1.5, yaw_deg=0.0))
        await asyncio.sleep(1.5)
        vn, ve, _ = sim.state().velocity_ned_m_s
        assert ve == pytest.approx(-1.5, abs=0.3)
        assert abs(vn) < 0.3
        await v.stop_offboard()

    flight.run(fly())
    flight.wait_for(lambda t: t.flight_mode == "HOLD", 3.0, "HOLD after offboard stop")
    frames = {sp.frame for sp in sim.setpoints}
    assert {8, 1} <= frames  # BODY_NED and LOCAL_NED setpoints arrived


def test_session_clamps_are_never_exceeded(flight: Flight) -> None:
    sim = flight.sim
    session = engaged_session(flight)
    n0 = len(sim.setpoints)

    async def fly() -> list[tuple[float, float]]:
        feeder = asyncio.ensure_future(feed(session, VelocityCommand(9.0, 9.0, -5.0, 400.0), 3.0))
        speeds = await sample(sim, 3.0, lambda s: math.hypot(*s.velocity_ned_m_s[:2]))
        await feeder
        await session.stop()
        return speeds

    speeds = flight.run(fly())
    received = sim.setpoints[n0:]
    assert len(received) > 50
    for sp in received:
        assert math.hypot(sp.vx, sp.vy) <= 2.0 + 1e-3
        assert abs(sp.vz) <= 1.0 + 1e-3
        assert abs(math.degrees(sp.yaw_rate)) <= 45.0 + 1e-2
    assert max(s for _, s in speeds) <= 2.0 + 0.15  # the vehicle itself never flew faster than the cap
    # Rates of change between consecutive distinct setpoints (MAVSDK repeats the last one in between).
    distinct = [sp for prev, sp in itertools.pairwise(received) if (sp.vx, sp.vy) != (prev.vx, prev.vy)]
    for a, b in itertools.pairwise(distinct):
        if math.hypot(b.vx, b.vy) > 1e-3 and b.t - a.t > 0.02:  # the STOP zero skips the ramp
            assert math.hypot(b.vx - a.vx, b.vy - a.vy) <= 2.0 * (b.t - a.t) + 0.1


def test_watchdog_stops_the_drone_when_target_data_goes_stale(flight: Flight) -> None:
    sim = flight.sim
    session = engaged_session(flight, stale_after_s=0.3, hold_after_s=3.0)

    async def fly() -> tuple[float, list[tuple[float, float]]]:
        await feed(session, VelocityCommand(forward_m_s=1.5), 2.5)
        last_data = sim.now()
        trace = await sample(sim, 2.5, lambda s: math.hypot(*s.velocity_ned_m_s[:2]))
        return last_data, trace

    last_data, trace = flight.run(fly())
    zero_at = next(sp.t for sp in sim.setpoints if sp.t > last_data and math.hypot(sp.vx, sp.vy) < 1e-6)
    assert zero_at - last_data <= 0.3 + 0.06, "zero velocity must be commanded within stale_after_s"
    assert trace[0][1] > 1.0
    stopped = next(t for t, s in trace if s < 0.15)
    assert stopped < 0.3 + 1.2  # stale -> zero command, then the vehicle brakes (its own accel limit)
    assert session.state is SessionState.ENGAGED  # not yet Hold: that comes after hold_after_s
    flight.run(session.stop())


def test_geofence_is_never_crossed(flight: Flight) -> None:
    sim = flight.sim
    flight.airborne()
    p = sim.state().position_ned_m
    fence = Geofence(radius_m=6.0, min_alt_m=1.0, max_alt_m=30.0, home=PositionNed(p[0], p[1], 0.0))
    session = engaged_session(flight, geofence=fence)

    def dist(s: Any) -> float:
        return math.hypot(s.position_ned_m[0] - p[0], s.position_ned_m[1] - p[1])

    async def fly() -> list[tuple[float, float]]:
        feeder = asyncio.ensure_future(feed(session, VelocityCommand(forward_m_s=2.0, down_m_s=1.0), 7.0))
        trace = await sample(sim, 7.0, dist)
        await feeder
        return trace

    trace = flight.run(fly())
    assert max(d for _, d in trace) < 6.0
    assert max(d for _, d in trace) > 3.0  # it did fly towards the fence
    assert -sim.state().position_ned_m[2] > 1.0  # the floor held too
    assert session.state is SessionState.ENGAGED  # cut at the soft boundary, never crossed
    assert any(e.kind == "geofence" for e in session.log)
    flight.run(session.stop())


def test_a_mode_change_by_another_gcs_disengages(flight: Flight) -> None:
    sim = flight.sim
    session = engaged_session(flight)
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.local_port}", source_system=200)
    try:

        async def fly() -> None:
            feeder = asyncio.ensure_future(feed(session, VelocityCommand(forward_m_s=0.5), 4.0))
            await asyncio.sleep(0.5)
            other.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 3, 0, 0, 0, 0, 0)
            for _ in range(60):
                if session.state is not SessionState.ENGAGED:
                    break
                await asyncio.sleep(0.05)
            await feeder

        flight.run(fly())
    finally:
        other.close()
    assert session.state is SessionState.IDLE
    assert "POSCTL" in session.reason
    assert sim.state().mode == "POSCTL"  # the GCS did not fight the other pilot


def test_stop_puts_the_vehicle_in_hold(flight: Flight) -> None:
    sim = flight.sim
    session = engaged_session(flight)

    async def fly() -> float:
        feeder = asyncio.ensure_future(feed(session, VelocityCommand(right_m_s=1.0), 1.5))
        await feeder
        t0 = time.monotonic()
        await session.stop()
        for _ in range(300):
            if sim.state().mode == "HOLD":
                break
            await asyncio.sleep(0.01)
        return time.monotonic() - t0

    took = flight.run(fly())
    assert took < 1.0
    assert session.state is SessionState.STOPPED
    flight.wait_for(lambda t: t.flight_mode == "HOLD", 2.0, "HOLD in telemetry")


def test_oracle_follow_keeps_the_target_in_view(flight: Flight) -> None:
    sim = flight.sim
    flight.airborne()
    session = engaged_session(flight)
    servo = Servo(k_x=4.0, k_y=4.0)

    async def fly() -> list[tuple[float, float, bool, float]]:
        trace = await oracle_follow(
            sim, session, servo, duration_s=10.0, radius_m=3.0, speed_m_s=0.6, box_noise_px=3.0
        )
        await session.stop()
        return trace

    trace = flight.run(fly(), 30.0)
    assert all(visible for _, _, visible, _ in trace)
    errors = [e for t, e, _, _ in trace if t > 2.0]
    assert sum(errors) / len(errors) < 1.0
    assert session.state is SessionState.STOPPED


def test_land_and_disarm(flight: Flight) -> None:
    flight.run(flight.vehicle.land())
    flight.wait_for(lambda t: not t.armed and not t.in_air, 20.0, "landed and disarmed")
    with pytest.raises(FlightError, match="engage refused"):
        flight.run(OffboardSession(flight.vehicle).engage())


def test_a_vehicle_that_never_answers_times_out() -> None:
    async def connect() -> None:
        v = MavsdkVehicle(f"udpin://0.0.0.0:{free_udp_port()}", connect_timeout_s=1.0)
        await v.connect()

    t0 = time.monotonic()
    with pytest.raises(FlightError, match=r"no vehicle heard on udpin://0\.0\.0\.0:\d+ within 1 s"):
        asyncio.run(asyncio.wait_for(connect(), 10.0))
    assert time.monotonic() - t0 < 5.0


def test_commands_before_connect_fail_clearly() -> None:
    with pytest.raises(FlightError, match="not connected"):
        asyncio.run(MavsdkVehicle().arm())
