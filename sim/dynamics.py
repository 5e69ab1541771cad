"""Multicopter dynamics at the level of PX4's velocity controller: pure and deterministic given dt.

Frames: local NED (north, east, down; metres) with the ground plane at down = 0 (home height); body FRD.
Yaw in degrees, 0 = north, clockwise positive, wrapped to (-180, 180].

The vehicle tracks a velocity target with a first-order time constant (``tau_s``), limited in speed and
acceleration like PX4 (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_ACC_HOR, MPC_ACC_UP/DOWN_MAX). A
disturbance (wind gusts) accelerates the vehicle through drag; the controller estimates and rejects it
with a lag (PX4's velocity integrator), so gusts show up as transient velocity errors. The thrust cannot
turn at once: the tilt, and with it the horizontal thrust acceleration, follows what the velocity controller
asks for with PX4's attitude-loop time constant (``attitude_tau_s``, 1 / MC_ROLL_P = 1 / 6.5 s), so a
velocity step tilts the vehicle (and its body-fixed camera) over a few frames, not within one physics step.
Roll and pitch follow from the horizontal acceleration the thrust produces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

GRAVITY_M_S2 = 9.81
_DRAG_PER_S = 0.25  # linear drag of the air-relative velocity, 1/s
_INTEGRATOR_TAU_S = 1.0  # lag of the controller's disturbance estimate, s
_YAW_TAU_S = 0.1  # yaw-rate response time constant, s
_YAW_P_PER_S = 2.0  # yaw-angle P gain: deg/s of rate per deg of error
_MAX_TILT_ACCEL_M_S2 = GRAVITY_M_S2 * math.tan(math.radians(35.0))  # PX4 MPC_TILTMAX_AIR
_LIFTOFF_ACCEL_M_S2 = 0.5  # upward thrust acceleration that leaves the ground, m/s^2


@dataclass(frozen=True)
class Limits:
    """Speed, acceleration and yaw-rate limits (PX4 defaults), time constant of velocity tracking."""

    xy_vel_max_m_s: float = 12.0
    z_vel_max_up_m_s: float = 3.0
    z_vel_max_dn_m_s: float = 1.5
    acc_hor_m_s2: float = 3.0
    acc_up_m_s2: float = 4.0
    acc_down_m_s2: float = 3.0
    yaw_rate_max_deg_s: float = 45.0
    tau_s: float = 0.3
    attitude_tau_s: float = 1.0 / 6.5


@dataclass(frozen=True)
class Target:
    """What the flight controller asks of the vehicle for one step.

    Attributes:
        velocity_ned_m_s: wanted velocity (north, east, down), m/s; clamped to the limits.
        yaw_deg: wanted heading, degrees; used when ``yaw_rate_deg_s`` is None.
        yaw_rate_deg_s: wanted yaw rate, deg/s (clockwise positive); None to steer to ``yaw_deg``.
        motors_on: False when disarmed: no thrust, the vehicle falls or rests on the ground.
    """

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float | None = None
    yaw_rate_deg_s: float | None = 0.0
    motors_on: bool = True


@dataclass(frozen=True)
class BodyState:
    """The vehicle's physical state.

    Attributes:
        t_s: simulated time, s.
        position_ned_m / velocity_ned_m_s / accel_ned_m_s2: NED, m, m/s, m/s^2.
        yaw_deg / yaw_rate_deg_s: heading and its rate.
        roll_deg / pitch_deg: attitude from the thrust's horizontal acceleration (FRD: pitch < 0 when
            accelerating forward, roll > 0 when accelerating right).
        on_ground: in contact with the ground (down >= 0 and not climbing).
        battery_remaining: 0..1.
        disturbance_est_m_s2: the controller's estimate of the disturbance acceleration, NED.
        thrust_accel_ne_m_s2: the horizontal acceleration the tilted thrust produces now (north, east),
            m/s^2; it lags the controller's demand by the attitude loop (Limits.attitude_tau_s).
    """

    t_s: float = 0.0
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    yaw_rate_deg_s: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    on_ground: bool = True
    battery_remaining: float = 1.0
    disturbance_est_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust_accel_ne_m_s2: tuple[float, float] = (0.0, 0.0)


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0


def clamp_velocity(v_ned: np.ndarray, limits: Limits) -> np.ndarray:
    """Clamp a wanted NED velocity (3, float) to the horizontal norm and the up/down limits."""
    out = np.array(v_ned, dtype=float)
    horizontal = math.hypot(out[0], out[1])
    if horizontal > limits.xy_vel_max_m_s > 0.0:
        out[:2] *= limits.xy_vel_max_m_s / horizontal
    out[2] = min(max(out[2], -limits.z_vel_max_up_m_s), limits.z_vel_max_dn_m_s)
    return out


def _thrust_accel(v: np.ndarray, v_target: np.ndarray, d_est: np.ndarray, limits: Limits) -> np.ndarray:
    """Acceleration the thrust produces (3, NED m/s^2): limited first-order tracking minus the estimate.

    The limits apply to the tracking part, like PX4's acceleration-limited setpoints; disturbance
    rejection comes on top of it (bounded by the tilt limit).
    """
    a = (v_target - v) / limits.tau_s
    horizontal = math.hypot(a[0], a[1])
    if horizontal > limits.acc_hor_m_s2:
        a[:2] *= limits.acc_hor_m_s2 / horizontal
    a[2] = min(max(a[2], -limits.acc_up_m_s2), limits.acc_down_m_s2)
    a = a - d_est
    horizontal = math.hypot(a[0], a[1])
    if horizontal > _MAX_TILT_ACCEL_M_S2:
        a[:2] *= _MAX_TILT_ACCEL_M_S2 / horizontal
    return a


def _tilt_lag(wanted: np.ndarray, state: BodyState, limits: Limits, dt: float) -> np.ndarray:
    """The thrust acceleration (3, NED m/s^2) after dt: the horizontal part moves towards `wanted` with the
    attitude loop's first-order lag (exact for a constant demand over dt); the vertical part is collective
    thrust, which is fast, and is taken as asked."""
    if limits.attitude_tau_s <= 0.0 or state.on_ground:
        return wanted
    k = 1.0 - math.exp(-dt / limits.attitude_tau_s)
    now = np.array(state.thrust_accel_ne_m_s2, dtype=float)
    out = np.array(wanted, dtype=float)
    out[:2] = now + (wanted[:2] - now) * k
    return out


def _yaw_step(state: BodyState, target: Target, limits: Limits, dt: float) -> tuple[float, float]:
    """New (yaw_deg, yaw_rate_deg_s) after dt."""
    if target.yaw_rate_deg_s is not None:
        wanted = target.yaw_rate_deg_s
    elif target.yaw_deg is not None:
        wanted = _YAW_P_PER_S * wrap_deg(target.yaw_deg - state.yaw_deg)
    else:
        wanted = 0.0
    wanted = min(max(wanted, -limits.yaw_rate_max_deg_s), limits.yaw_rate_max_deg_s)
    rate = state.yaw_rate_deg_s + (wanted - state.yaw_rate_deg_s) * min(1.0, dt / _YAW_TAU_S)
    return wrap_deg(state.yaw_deg + rate * dt), rate


def _attitude(a_thrust: np.ndarray, yaw_deg: float) -> tuple[float, float]:
    """(roll_deg, pitch_deg) that tilt the thrust to produce the horizontal acceleration."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    forward = c * a_thrust[0] + s * a_thrust[1]
    right = -s * a_thrust[0] + c * a_thrust[1]
    pitch = -math.degrees(math.atan2(forward, GRAVITY_M_S2))
    roll = math.degrees(math.atan2(right, GRAVITY_M_S2))
    return roll, pitch


def step(
    state: BodyState,
    target: Target,
    limits: Limits,
    dt: float,
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    battery_capacity_s: float = 1200.0,
) -> BodyState:
    """Advance the vehicle by ``dt`` seconds (semi-implicit Euler).

    Args:
        state: the state at ``state.t_s``.
        target: the controller's wanted velocity and yaw.
        limits: speed/acceleration/yaw-rate limits and the tracking time constant.
        dt: time step, s (> 0; 0.02 or less keeps the first-order lag accurate).
        wind_ned_m_s: air velocity, NED m/s (drag pushes the vehicle towards it).
        battery_capacity_s: hover time on a full battery, s.

    Returns:
        The state at ``state.t_s + dt``.
    """
    p = np.array(state.position_ned_m, dtype=float)
    v = np.array(state.velocity_ned_m_s, dtype=float)
    d_est = np.array(state.disturbance_est_m_s2, dtype=float)
    disturbance = _DRAG_PER_S * (np.array(wind_ned_m_s, dtype=float) - v)
    if target.motors_on:
        v_target = clamp_velocity(np.array(target.velocity_ned_m_s, dtype=float), limits)
        a_thrust = _tilt_lag(_thrust_accel(v, v_target, d_est, limits), state, limits, dt)
        d_est = d_est + (disturbance - d_est) * min(1.0, dt / _INTEGRATOR_TAU_S)
        yaw, yaw_rate = _yaw_step(state, target, limits, dt)
        gravity = np.zeros(3)
    else:
        a_thrust, d_est, yaw, yaw_rate = np.zeros(3), np.zeros(3), state.yaw_deg, 0.0
        gravity = np.array([0.0, 0.0, GRAVITY_M_S2])
    a = a_thrust + disturbance + gravity
    # Resting on the ground: friction holds it; only a commanded climb (thrust upward) lifts it off.
    touching = state.on_ground and a_thrust[2] > -_LIFTOFF_ACCEL_M_S2
    if touching:
        a, v, d_est = np.zeros(3), np.zeros(3), np.zeros(3)
    v = v + a * dt
    p = p + v * dt
    on_ground = touching
    if p[2] >= 0.0:
        p[2] = 0.0
        if v[2] >= 0.0:
            v, on_ground = np.zeros(3), True
    roll, pitch = _attitude(a_thrust, yaw) if not on_ground else (0.0, 0.0)
    drain = dt / battery_capacity_s * (1.0 if target.motors_on else 0.01)
    return replace(
        state,
        t_s=state.t_s + dt,
        position_ned_m=(float(p[0]), float(p[1]), float(p[2])),
        velocity_ned_m_s=(float(v[0]), float(v[1]), float(v[2])),
        accel_ned_m_s2=(float(a[0]), float(a[1]), float(a[2])),
        yaw_deg=yaw,
        yaw_rate_deg_s=yaw_rate if not on_ground else 0.0,
        roll_deg=roll,
        pitch_deg=pitch,
        on_ground=on_ground,
        battery_remaining=max(0.0, state.battery_remaining - drain),
        disturbance_est_m_s2=(float(d_est[0]), float(d_est[1]), float(d_est[2])),
        thrust_accel_ne_m_s2=(0.0, 0.0) if on_ground else (float(a_thrust[0]), float(a_thrust[1])),
    )


class WindGusts:
    """Seeded wind: a mean wind plus Ornstein-Uhlenbeck gusts, deterministic given seed and dt.

    Args:
        mean_ned_m_s: steady wind, NED m/s.
        gust_std_m_s: standard deviation of the gusts per axis (horizontal; vertical is a quarter), m/s.
        gust_tau_s: correlation time of the gusts, s.
        seed: random seed.
    """

    def __init__(
        self,
        mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        gust_std_m_s: float = 1.0,
        gust_tau_s: float = 2.0,
        seed: int = 0,
    ) -> None:
        self.mean_ned_m_s = np.array(mean_ned_m_s, dtype=float)
        self.gust_std_m_s = gust_std_m_s
        self.gust_tau_s = gust_tau_s
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        """Restart the gust sequence from the seed."""
        self._rng = np.random.default_rng(self._seed)
        self._gust = np.zeros(3)

    def sample(self, dt: float) -> tuple[float, float, float]:
        """Advance the gusts by dt seconds; returns the wind velocity, NED m/s."""
        alpha = math.exp(-dt / self.gust_tau_s)
        scale = self.gust_std_m_s * np.array([1.0, 1.0, 0.25]) * math.sqrt(1.0 - alpha * alpha)
        self._gust = alpha * self._gust + scale * self._rng.standard_normal(3)
        w = self.mean_ned_m_s + self._gust
        return float(w[0]), float(w[1]), float(w[2])
