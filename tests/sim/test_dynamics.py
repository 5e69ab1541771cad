"""Multicopter dynamics: pure steps with a fixed dt (no threads, no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.dynamics import BodyState, Limits, Target, WindGusts, clamp_velocity, step, wrap_deg

DT = 0.01
AIRBORNE = BodyState(position_ned_m=(0.0, 0.0, -10.0), on_ground=False)


def fly(state: BodyState, target: Target, seconds: float, limits: Limits | None = None, wind=None):
    """Step for `seconds`; returns (final state, list of states)."""
    limits = limits or Limits()
    states = []
    for _ in range(round(seconds / DT)):
        w = wind.sample(DT) if wind is not None else (0.0, 0.0, 0.0)
        state = step(state, target, limits, DT, w)
        states.append(state)
    return state, states


def test_small_step_tracks_with_the_time_constant() -> None:
    limits = Limits(tau_s=0.3, attitude_tau_s=0.0)  # the velocity loop alone: first order
    state, _ = fly(AIRBORNE, Target((0.5, 0.0, 0.0)), limits.tau_s, limits)
    assert state.velocity_ned_m_s[0] == pytest.approx(0.5 * (1 - math.exp(-1)), abs=0.04)
    state, _ = fly(state, Target((0.5, 0.0, 0.0)), 6.0, limits)  # the integrator removes the drag error
    assert state.velocity_ned_m_s[0] == pytest.approx(0.5, abs=0.01)


def test_small_step_with_the_attitude_loop_is_slower_and_barely_overshoots() -> None:
    """Velocity loop + attitude lag: second order, damping 0.5 * sqrt(tau / attitude_tau) ~ 0.7."""
    limits = Limits(tau_s=0.3)
    _, states = fly(AIRBORNE, Target((0.5, 0.0, 0.0)), 3.0, limits)
    v = np.array([s.velocity_ned_m_s[0] for s in states])
    at_tau = v[round(limits.tau_s / DT) - 1]
    assert 0.15 < at_tau < 0.5 * (1 - math.exp(-1)) - 0.04  # behind the first-order response
    assert v.max() < 0.5 * 1.1
    assert v[-1] == pytest.approx(0.5, abs=0.03)


def test_acceleration_is_limited() -> None:
    limits = Limits(acc_hor_m_s2=3.0)
    _, states = fly(AIRBORNE, Target((10.0, 0.0, 0.0)), 1.0, limits)
    speeds = np.array([s.velocity_ned_m_s[0] for s in states])
    assert np.max(np.diff(speeds)) / DT <= 3.0 + 1e-6
    # it did accelerate at (nearly) the limit, once tilted (the attitude loop costs ~ its time constant)
    assert speeds[-1] > 2.5 - limits.acc_hor_m_s2 * limits.attitude_tau_s


@pytest.mark.parametrize(
    ("wanted", "axis", "expected"),
    [((20.0, 0.0, 0.0), 0, 12.0), ((0.0, 0.0, -9.0), 2, -3.0), ((0.0, 0.0, 9.0), 2, 1.5)],
)
def test_speed_limits(wanted: tuple[float, float, float], axis: int, expected: float) -> None:
    high = BodyState(position_ned_m=(0.0, 0.0, -100.0), on_ground=False)
    state, _ = fly(high, Target(wanted), 8.0, Limits())
    assert state.velocity_ned_m_s[axis] == pytest.approx(expected, abs=0.05)


@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-20, 20))
def test_clamp_velocity_never_exceeds_limits(n: float, e: float, d: float) -> None:
    limits = Limits()
    v = clamp_velocity(np.array([n, e, d]), limits)
    assert math.hypot(v[0], v[1]) <= limits.xy_vel_max_m_s + 1e-9
    assert -limits.z_vel_max_up_m_s <= v[2] <= limits.z_vel_max_dn_m_s


def test_yaw_rate_is_limited_and_yaw_wraps() -> None:
    _, states = fly(AIRBORNE, Target(yaw_rate_deg_s=200.0), 6.0, Limits(yaw_rate_max_deg_s=45.0))
    rates = [s.yaw_rate_deg_s for s in states]
    assert max(rates) == pytest.approx(45.0, abs=1e-6)
    assert all(-180.0 < s.yaw_deg <= 180.0 for s in states)
    assert min(s.yaw_deg for s in states) < -90.0  # passed through +180 to the negative side


def test_yaw_angle_target_takes_the_short_way() -> None:
    start = BodyState(position_ned_m=(0, 0, -5), on_ground=False, yaw_deg=170.0)
    state, states = fly(start, Target(yaw_deg=-170.0, yaw_rate_deg_s=None), 3.0)
    assert state.yaw_deg == pytest.approx(-170.0, abs=0.5)
    assert all(abs(s.yaw_deg) > 160.0 for s in states)  # never swung through 0


def test_ground_stops_descent_and_reports_contact() -> None:
    low = BodyState(position_ned_m=(0.0, 0.0, -0.5), on_ground=False)
    state, states = fly(low, Target((1.0, 0.0, 1.5)), 2.0)
    assert all(s.position_ned_m[2] <= 0.0 for s in states)
    assert state.on_ground
    assert state.velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert state.position_ned_m[0] < 0.6  # friction holds it once down


def test_climb_leaves_the_ground_and_disarmed_vehicle_falls() -> None:
    state, _ = fly(BodyState(), Target((0.0, 0.0, -1.0)), 1.0)
    assert not state.on_ground
    assert state.position_ned_m[2] < -0.5
    fallen, states = fly(AIRBORNE, Target(motors_on=False), 3.0)
    assert fallen.on_ground
    assert fallen.position_ned_m[2] == 0.0
    assert max(s.velocity_ned_m_s[2] for s in states) > 10.0  # it fell, not descended


def test_attitude_follows_acceleration() -> None:
    east = BodyState(position_ned_m=(0, 0, -5), on_ground=False, yaw_deg=90.0)
    state, _ = fly(east, Target((0.0, 2.0, 0.0), yaw_deg=90.0, yaw_rate_deg_s=None), 0.2)
    assert state.pitch_deg < -5.0  # nose down to accelerate forward (east = forward here)
    assert abs(state.roll_deg) < 0.5
    state, _ = fly(AIRBORNE, Target((0.0, 2.0, 0.0)), 0.2)
    assert state.roll_deg > 5.0  # facing north, accelerating east = to the right


def test_tilt_lags_a_velocity_step_by_the_attitude_loop() -> None:
    """A velocity step tilts the vehicle over its attitude time constant, not in one physics step: the
    body-fixed camera sees the ground turn over a few frames (a real vehicle cannot turn its thrust at
    once)."""
    limits = Limits()
    wanted = math.degrees(math.atan2(limits.acc_hor_m_s2, 9.81))  # the tilt of the limited acceleration
    first = step(AIRBORNE, Target((0.0, 2.0, 0.0)), limits, DT)
    assert 0.0 < first.roll_deg < 0.15 * wanted
    _, states = fly(AIRBORNE, Target((0.0, 2.0, 0.0)), limits.attitude_tau_s)
    assert states[-1].roll_deg == pytest.approx((1.0 - math.exp(-1.0)) * wanted, rel=0.1)
    instant = step(AIRBORNE, Target((0.0, 2.0, 0.0)), Limits(attitude_tau_s=0.0), DT)
    assert instant.roll_deg == pytest.approx(wanted, rel=0.02)


def test_battery_drains_only_noticeably_when_motors_run() -> None:
    flying, _ = fly(AIRBORNE, Target(), 12.0)
    resting, _ = fly(BodyState(), Target(motors_on=False), 12.0)
    assert flying.battery_remaining == pytest.approx(1.0 - 12.0 / 1200.0, abs=1e-6)
    assert 1.0 - resting.battery_remaining < 0.05 * (1.0 - flying.battery_remaining)


def test_wind_gusts_are_seeded_and_rejected_in_the_mean() -> None:
    a = [WindGusts((3.0, 0.0, 0.0), seed=7).sample(DT) for _ in range(3)]
    g1, g2 = WindGusts((3.0, 0.0, 0.0), seed=7), WindGusts((3.0, 0.0, 0.0), seed=7)
    s1 = [g1.sample(DT) for _ in range(200)]
    assert s1 == [g2.sample(DT) for _ in range(200)]
    assert s1 != [WindGusts((3.0, 0.0, 0.0), seed=8).sample(DT) for _ in range(200)]
    assert a[0] != (3.0, 0.0, 0.0)
    steady, _ = fly(AIRBORNE, Target(), 8.0, wind=WindGusts((3.0, 0.0, 0.0), gust_std_m_s=0.0))
    assert abs(steady.velocity_ned_m_s[0]) < 0.1  # the integrator cancelled the steady wind
    _, gusty = fly(AIRBORNE, Target(), 20.0, wind=WindGusts((0.0, 0.0, 0.0), gust_std_m_s=3.0, seed=1))
    assert max(abs(s.velocity_ned_m_s[0]) for s in gusty) > 0.1  # gusts still push it around


def test_step_is_deterministic() -> None:
    target = Target((1.0, -2.0, -0.5), yaw_rate_deg_s=20.0)
    assert fly(AIRBORNE, target, 1.0)[0] == fly(AIRBORNE, target, 1.0)[0]


@given(st.floats(-1e4, 1e4))
def test_wrap_deg_range(angle: float) -> None:
    wrapped = wrap_deg(angle)
    assert -180.0 < wrapped <= 180.0
    assert math.isclose(math.cos(math.radians(wrapped)), math.cos(math.radians(angle)), abs_tol=1e-6)
