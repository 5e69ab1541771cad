"""The offboard session against a fake vehicle: engage rules, stream rate, watchdog, clamps, fence, STOP."""

import asyncio
import math
from collections.abc import Coroutine
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.flight.geofence import Geofence, body_to_ned, ned_to_body
from server.flight.offboard import FlightEvent, Limits, OffboardSession, SessionState
from server.flight.types import FlightError, PositionNed, VelocityCommand
from tests.flight.fake_vehicle import FakeVehicle

speeds = st.floats(-50.0, 50.0, allow_nan=False)
commands = st.builds(VelocityCommand, speeds, speeds, speeds, st.floats(-500.0, 500.0, allow_nan=False))


def run(coro: Coroutine[Any, Any, Any]) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 20.0))


def session(vehicle: FakeVehicle, **kw: Any) -> OffboardSession:
    kw.setdefault("geofence", Geofence(radius_m=20.0, min_alt_m=1.0, max_alt_m=30.0))
    return OffboardSession(vehicle, Limits(), **kw)


AIRBORNE = PositionNed(0.0, 0.0, -5.0)


@pytest.mark.parametrize(
    ("telemetry", "why"),
    [
        ({"armed": False}, "not armed"),
        ({"in_air": False}, "not in the air"),
        ({"health_ok": False}, "health"),
        ({"connected": False}, "no link"),
        ({"position_ned": PositionNed(30.0, 0.0, -5.0)}, "geofence"),
    ],
)
def test_engage_is_refused_unless_armed_in_air_healthy_inside_the_fence(telemetry: dict, why: str) -> None:
    v = FakeVehicle(**{"position_ned": AIRBORNE, **telemetry})
    s = session(v)
    with pytest.raises(FlightError, match=why):
        run(s.engage())
    assert "start_offboard" not in v.calls
    assert s.state is SessionState.IDLE


def test_engage_sends_a_setpoint_first_then_streams_at_rate() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        s = session(v, rate_hz=25.0)
        await s.engage()
        assert v.calls[:2] == ["set_velocity_body", "start_offboard"]
        n0 = len(v.sent)
        for _ in range(10):
            s.submit(VelocityCommand(forward_m_s=0.5))
            await asyncio.sleep(0.05)
        rate = (len(v.sent) - n0) / 0.5
        assert rate >= 20.0
        assert s.state is SessionState.ENGAGED
        await s.stop()

    run(scenario())


def test_watchdog_zeroes_stale_commands_then_holds() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        s = session(v, stale_after_s=0.2, hold_after_s=0.6)
        await s.engage()
        for _ in range(10):
            s.submit(VelocityCommand(forward_m_s=1.0), stamp=s._clock())
            await asyncio.sleep(0.03)
        assert s.last_sent.forward_m_s > 0.0
        assert not s.stale  # what the operator's chip shows: fresh data
        last_data = s._clock()
        await asyncio.sleep(0.3)
        assert s.last_sent.forward_m_s == 0.0
        assert s.stale
        age = s.data_age_s()
        assert age is not None
        assert 0.3 <= age < 0.6
        zero_t = next(e.t for e in s.log if e.kind == "watchdog")
        assert zero_t - last_data <= 0.2 + 0.06  # within stale_after_s plus ~one tick
        await asyncio.sleep(0.5)
        assert s.state is SessionState.STOPPED
        assert "stop_offboard" in v.calls
        assert "watchdog" in s.reason
        assert s.data_age_s() is None  # not engaged: no data to be stale
        assert not s.stale

    run(scenario())


@given(commands)
def test_clamp_never_exceeds_the_limits(cmd: VelocityCommand) -> None:
    lim = Limits()
    out = lim.clamp(cmd)
    assert out.horizontal_m_s <= lim.max_horizontal_m_s + 1e-9
    assert abs(out.down_m_s) <= lim.max_vertical_m_s + 1e-12
    assert abs(out.yawspeed_deg_s) <= lim.max_yawspeed_deg_s + 1e-12


@given(commands, commands, st.floats(0.001, 0.2))
def test_ramp_never_exceeds_the_acceleration_limits(
    a: VelocityCommand, b: VelocityCommand, dt: float
) -> None:
    lim = Limits()
    out = lim.ramp(a, b, dt)
    step_h = math.hypot(out.forward_m_s - a.forward_m_s, out.right_m_s - a.right_m_s)
    assert step_h <= lim.max_horizontal_accel_m_s2 * dt * (1 + 1e-9) + 1e-12
    assert abs(out.down_m_s - a.down_m_s) <= lim.max_vertical_accel_m_s2 * dt + 1e-9
    assert abs(out.yawspeed_deg_s - a.yawspeed_deg_s) <= lim.max_yaw_accel_deg_s2 * dt + 1e-9


def test_streamed_setpoints_respect_clamps_and_rates() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        s = session(v)
        await s.engage()
        for i in range(20):
            s.submit(VelocityCommand(10.0 * (-1) ** i, 10.0, -10.0, 300.0))
            await asyncio.sleep(0.02)
        await s.stop()
        for prev, cur in zip(v.sent, v.sent[1:], strict=False):
            assert cur.horizontal_m_s <= 2.0 + 1e-9
            assert abs(cur.yawspeed_deg_s) <= 45.0 + 1e-9
            if cur != VelocityCommand():  # zeros of STOP skip the ramp
                assert (
                    math.hypot(cur.forward_m_s - prev.forward_m_s, cur.right_m_s - prev.right_m_s)
                    <= 2.0 * 0.081
                )

    run(scenario())


@pytest.mark.parametrize(
    "bad", [VelocityCommand(math.nan), VelocityCommand(0, math.inf), VelocityCommand(0, 0, 0, -math.inf)]
)
def test_non_finite_commands_are_refused_and_never_sent(bad: VelocityCommand) -> None:
    v = FakeVehicle(position_ned=AIRBORNE)
    s = session(v)
    with pytest.raises(FlightError, match="non-finite"):
        s.submit(bad)
    assert any(e.kind == "refused" for e in s.log)
    assert all(c.is_finite() for c in v.sent)


def test_a_mode_change_by_another_pilot_disengages_without_touching_the_mode() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        s = session(v)
        await s.engage()
        s.submit(VelocityCommand(forward_m_s=1.0))
        await asyncio.sleep(0.1)
        v.set(flight_mode="POSCTL")
        await asyncio.sleep(0.1)
        assert s.state is SessionState.IDLE
        assert "POSCTL" in s.reason
        assert "hold" not in v.calls
        assert "stop_offboard" not in v.calls
        assert v.sent[-1] == VelocityCommand()  # MAVSDK keeps resending a zero, not the old command

    run(scenario())


def test_stop_works_even_when_the_stream_died_and_falls_back_to_hold() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        events: list[FlightEvent] = []
        s = session(v, on_event=events.append)
        await s.engage()
        assert s._task is not None
        s._task.cancel()  # the stream task is gone
        await asyncio.sleep(0.05)
        v.fail = {"stop_offboard"}
        await s.stop()
        assert v.calls[-2:] == ["stop_offboard", "hold"]
        assert s.state is SessionState.STOPPED
        assert any("Hold via hold" in e.message for e in events)
        v.fail = {"stop_offboard", "hold"}
        with pytest.raises(FlightError, match="did not accept Hold"):
            await s.stop()

    run(scenario())


def test_stop_without_engage_still_holds() -> None:
    v = FakeVehicle(position_ned=AIRBORNE)
    run(session(v).stop())
    assert "stop_offboard" in v.calls


def test_geofence_cuts_outward_commands_and_holds_on_crossing() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=PositionNed(18.9, 0.0, -5.0), yaw_deg=0.0)
        s = session(v)
        await s.engage()
        for _ in range(10):
            s.submit(VelocityCommand(forward_m_s=2.0, right_m_s=1.0))  # north = outward here
            await asyncio.sleep(0.03)
        assert abs(s.last_sent.forward_m_s) < 1e-9  # outward part cut
        assert s.last_sent.right_m_s > 0.0  # tangential part kept
        v.set(position_ned=PositionNed(20.5, 0.0, -5.0))
        await asyncio.sleep(0.1)
        assert s.state is SessionState.STOPPED
        assert "geofence" in s.reason
        assert "stop_offboard" in v.calls

    run(scenario())


@given(speeds, speeds, st.floats(-180.0, 180.0))
def test_body_ned_round_trip(f: float, r: float, yaw: float) -> None:
    back = ned_to_body(body_to_ned(VelocityCommand(f, r, 0.3), yaw), yaw, 0.0)
    assert (back.forward_m_s, back.right_m_s, back.down_m_s) == pytest.approx((f, r, 0.3), abs=1e-9)


@given(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0), st.floats(0.0, 40.0), speeds, speeds, speeds)
def test_fence_limit_respects_the_braking_curve(
    n: float, e: float, alt: float, vn: float, ve: float, vd: float
) -> None:
    fence = Geofence(radius_m=20.0, min_alt_m=1.0, max_alt_m=30.0)
    p = PositionNed(n, e, -alt)
    cn, ce, cd = fence.limit(p, (vn, ve, vd))
    r = math.hypot(n, e)
    if r > 1e-6:
        outward = (cn * n + ce * e) / r
        assert outward <= math.sqrt(2.0 * max(0.0, 20.0 - 1.5 - r)) + 1e-9
    assert -cd <= math.sqrt(2.0 * max(0.0, 30.0 - 0.5 - alt)) + 1e-9
    assert cd <= math.sqrt(2.0 * max(0.0, alt - 1.0 - 0.5)) + 1e-9


def test_link_loss_while_engaged_stops_the_session() -> None:
    async def scenario() -> None:
        v = FakeVehicle(position_ned=AIRBORNE)
        s = session(v)
        await s.engage()
        s.submit(VelocityCommand(forward_m_s=1.0))
        await asyncio.sleep(0.1)
        v.set(connected=False)
        await asyncio.sleep(0.1)
        assert s.state is SessionState.STOPPED
        assert "link" in s.reason

    run(scenario())
