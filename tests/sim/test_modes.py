"""PX4 mode rules of the Commander, in simulated time (no threads, no sockets)."""

from __future__ import annotations

import math

import pytest

from sim.dynamics import BodyState, Limits, step
from sim.modes import Commander, CommandResult, FlightMode, LandedState, Setpoint
from sim.params import ParamError, ParamStore

DT = 0.01


class Bench:
    """A Commander flying the dynamics in simulated time."""

    def __init__(self, **params: float) -> None:
        self.events: list[tuple[float, str]] = []
        self.params = ParamStore(params)
        self.c = Commander(self.params, lambda t, text: self.events.append((t, text)))
        self.state = BodyState()
        self.limits = Limits()

    @property
    def t(self) -> float:
        return self.state.t_s

    def run(self, seconds: float, setpoint: Setpoint | None = None) -> None:
        for _ in range(round(seconds / DT)):
            if setpoint is not None:
                self.c.offboard_setpoint(self.t, setpoint)
            self.state = step(self.state, self.c.update(self.t, self.state), self.limits, DT)

    def run_until(self, pred, timeout_s: float, setpoint: Setpoint | None = None) -> float:
        start = self.t
        while not pred():
            assert self.t - start < timeout_s, f"not reached in {timeout_s} s; events {self.events}"
            self.run(DT, setpoint)
        return self.t - start

    def airborne(self, alt_m: float = 2.5) -> None:
        assert self.c.arm(self.t, self.state) is CommandResult.ACCEPTED
        assert self.c.takeoff(self.t, self.state, alt_m) is CommandResult.ACCEPTED
        self.run_until(lambda: self.c.mode is FlightMode.HOLD, 15.0)


@pytest.mark.parametrize(
    ("mode", "custom_mode"),
    [
        (FlightMode.HOLD, 4 << 16 | 3 << 24),
        (FlightMode.TAKEOFF, 4 << 16 | 2 << 24),
        (FlightMode.LAND, 4 << 16 | 6 << 24),
        (FlightMode.RTL, 4 << 16 | 5 << 24),
        (FlightMode.OFFBOARD, 6 << 16),
        (FlightMode.POSCTL, 3 << 16),
    ],
)
def test_px4_custom_modes(mode: FlightMode, custom_mode: int) -> None:
    assert mode.custom_mode == custom_mode
    assert FlightMode.from_main_sub(custom_mode >> 16 & 0xFF, custom_mode >> 24) is mode


def test_takeoff_climbs_to_the_altitude_then_holds() -> None:
    b = Bench(MPC_TKO_SPEED=1.5)
    b.c.arm(b.t, b.state)
    b.c.takeoff(b.t, b.state, None)
    b.run(0.5)
    assert b.c.landed_state(b.state) is LandedState.TAKEOFF
    b.run_until(lambda: b.c.mode is FlightMode.HOLD, 10.0)
    assert -b.state.position_ned_m[2] == pytest.approx(b.params["MIS_TAKEOFF_ALT"], abs=0.15)
    b.run(3.0)
    assert -b.state.position_ned_m[2] == pytest.approx(b.params["MIS_TAKEOFF_ALT"], abs=0.05)
    assert b.c.landed_state(b.state) is LandedState.IN_AIR


def test_takeoff_needs_arming_and_arming_needs_ground() -> None:
    b = Bench()
    assert b.c.takeoff(b.t, b.state, None) is CommandResult.DENIED
    b.airborne()
    b.c.disarm(b.t, b.state, force=True)
    b.run(0.1)
    assert b.c.arm(b.t, b.state) is CommandResult.DENIED  # falling, not landed
    assert any("arming refused: not landed" in text for _, text in b.events)


def test_offboard_needs_a_fresh_setpoint_and_fails_safe_to_hold() -> None:
    b = Bench(COM_OF_LOSS_T=1.0)
    b.airborne()
    assert b.c.set_mode(b.t, b.state, FlightMode.OFFBOARD) is CommandResult.DENIED
    forward = Setpoint(velocity_ned_m_s=(1.0, 0.0, 0.0), yaw_rate_deg_s=0.0)
    b.run(0.6, forward)
    assert b.c.set_mode(b.t, b.state, FlightMode.OFFBOARD) is CommandResult.ACCEPTED
    b.run(2.0, forward)
    assert b.state.velocity_ned_m_s[0] == pytest.approx(1.0, abs=0.1)
    lost = b.run_until(lambda: b.c.mode is not FlightMode.OFFBOARD, 3.0)  # setpoints stop
    assert lost == pytest.approx(1.0, abs=0.05)
    assert b.c.mode is FlightMode.HOLD
    b.run(3.0)
    assert math.hypot(*b.state.velocity_ned_m_s[:2]) < 0.05


def test_land_descends_slowly_near_the_ground_and_auto_disarms() -> None:
    b = Bench(COM_DISARM_LAND=2.0, MPC_LAND_SPEED=0.7)
    b.airborne(8.0)
    assert b.c.set_mode(b.t, b.state, FlightMode.LAND) is CommandResult.ACCEPTED
    b.run(1.0)
    assert b.c.landed_state(b.state) is LandedState.LANDING
    assert b.state.velocity_ned_m_s[2] > 0.8  # faster above MPC_LAND_ALT2
    b.run_until(lambda: -b.state.position_ned_m[2] < 1.0, 20.0)
    assert b.state.velocity_ned_m_s[2] == pytest.approx(0.7, abs=0.05)
    b.run_until(lambda: b.state.on_ground, 5.0)
    assert b.c.armed
    waited = b.run_until(lambda: not b.c.armed, 5.0)
    assert waited == pytest.approx(2.0, abs=0.05)
    assert b.events[-1][1] == "auto-disarmed after landing"


def test_disarm_in_air_needs_force() -> None:
    b = Bench()
    b.airborne()
    assert b.c.disarm(b.t, b.state) is CommandResult.DENIED
    assert b.c.armed
    assert b.c.disarm(b.t, b.state, force=True) is CommandResult.ACCEPTED
    b.run_until(lambda: b.state.on_ground, 5.0)


def test_armed_without_takeoff_disarms_itself() -> None:
    b = Bench(COM_DISARM_PRFLT=3.0)
    b.c.arm(b.t, b.state)
    waited = b.run_until(lambda: not b.c.armed, 5.0)
    assert waited == pytest.approx(3.0, abs=0.05)


def test_rtl_climbs_flies_home_and_lands() -> None:
    b = Bench(RTL_RETURN_ALT=5.0, COM_DISARM_LAND=0.5)
    b.airborne()
    b.c.offboard_setpoint(b.t, Setpoint(position_ned_m=(8.0, -6.0, -2.5)))
    b.c.set_mode(b.t, b.state, FlightMode.OFFBOARD)
    b.run(8.0, Setpoint(position_ned_m=(8.0, -6.0, -2.5)))
    assert b.state.position_ned_m[:2] == pytest.approx((8.0, -6.0), abs=0.2)
    b.c.set_mode(b.t, b.state, FlightMode.RTL)
    highest = 0.0
    while b.c.armed:
        b.run(0.05)
        highest = max(highest, -b.state.position_ned_m[2])
        assert b.t < 60.0, b.events
    assert highest == pytest.approx(5.0, abs=0.3)
    assert math.hypot(*b.state.position_ned_m[:2]) < 0.3
    assert b.state.on_ground


def test_geofence_breach_switches_to_hold() -> None:
    b = Bench(GF_MAX_HOR_DIST=5.0)
    b.airborne()
    away = Setpoint(velocity_ned_m_s=(3.0, 0.0, 0.0), yaw_rate_deg_s=0.0)
    b.c.offboard_setpoint(b.t, away)
    b.c.set_mode(b.t, b.state, FlightMode.OFFBOARD)
    b.run_until(lambda: b.c.mode is FlightMode.HOLD, 10.0, away)
    assert any("geofence" in text for _, text in b.events)
    b.run(3.0, away)  # setpoints keep coming but Hold ignores them
    assert b.state.position_ned_m[0] < 7.0


def test_body_and_yaw_setpoints() -> None:
    b = Bench()
    b.airborne()
    turn = Setpoint(velocity_ned_m_s=(0.0, 0.0, 0.0), yaw_deg=90.0)
    b.c.offboard_setpoint(b.t, turn)
    b.c.set_mode(b.t, b.state, FlightMode.OFFBOARD)
    b.run(4.0, turn)
    assert b.state.yaw_deg == pytest.approx(90.0, abs=1.0)


def test_params_refuse_unknown_and_out_of_range() -> None:
    store = ParamStore()
    with pytest.raises(ParamError, match="unknown"):
        store.set("NOT_A_PARAM", 1.0)
    with pytest.raises(ParamError, match="outside"):
        store.set("MPC_XY_VEL_MAX", 99.0)
    with pytest.raises(ParamError, match="outside"):
        store.set("COM_OF_LOSS_T", float("nan"))
    assert store.set("MPC_XY_VEL_MAX", 5.0) == 5.0
    assert store["MPC_XY_VEL_MAX"] == 5.0
