"""PX4 flight modes and the commander/navigator rules, without threads or MAVLink.

``Commander`` decides, each physics step, what velocity the vehicle should fly (a ``dynamics.Target``),
following PX4's rules: offboard needs a fresh setpoint to engage and falls back (COM_OF_LOSS_T) when they
stop; takeoff climbs to MIS_TAKEOFF_ALT then holds; land descends and auto-disarms (COM_DISARM_LAND);
RTL climbs to RTL_RETURN_ALT, flies home and lands; disarming in the air needs force; the geofence
(GF_MAX_HOR_DIST / GF_MAX_VER_DIST) switches to Hold. Frames: local NED, m; yaw degrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, IntEnum

from sim.dynamics import BodyState, Target
from sim.params import ParamStore

OFFBOARD_ENGAGE_MAX_AGE_S = 0.5  # a setpoint younger than this is needed to enter offboard
_POS_GAIN_PER_S = 1.0  # horizontal position controller P gain, (m/s) per m
_ALT_GAIN_PER_S = 1.5  # vertical position P gain, (m/s) per m (damping 0.75 with tau 0.3 s)
_REACHED_M = 0.1  # altitude/position tolerance that ends a takeoff or RTL leg


class FlightMode(Enum):
    """PX4 modes as (main mode, sub mode) of px4_custom_mode.h."""

    POSCTL = (3, 0)
    HOLD = (4, 3)
    TAKEOFF = (4, 2)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: main << 16 | sub << 24."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode | None:
        """The mode for DO_SET_MODE's (param2, param3); None if not simulated."""
        if main in (3, 6):
            sub = 0
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return None


class CommandResult(IntEnum):
    """Outcome of a command; the numbers are MAV_RESULT's."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


Vec3 = tuple[float, float, float]
OptVec3 = tuple[float | None, float | None, float | None]


@dataclass(frozen=True)
class Setpoint:
    """An offboard setpoint in local NED; None fields are ignored (SET_POSITION_TARGET type_mask)."""

    position_ned_m: OptVec3 = (None, None, None)
    velocity_ned_m_s: OptVec3 = (None, None, None)
    yaw_deg: float | None = None
    yaw_rate_deg_s: float | None = None


def _clamp_norm2(vx: float, vy: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(vx, vy)
    if norm > limit > 0.0:
        return vx * limit / norm, vy * limit / norm
    return vx, vy


class Commander:
    """PX4's mode logic over a ``BodyState``; every method takes the time ``t`` (s) explicitly.

    Args:
        params: live parameter values (read on every step, so PARAM_SET takes effect at once).
        log: called with (t, text) for every mode change, refusal and failsafe.
    """

    def __init__(self, params: ParamStore, log: Callable[[float, str], None]) -> None:
        self.params = params
        self._log = log
        self.mode = FlightMode.HOLD
        self.armed = False
        self.setpoint: Setpoint | None = None
        self.setpoint_t = -math.inf
        self._hold: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
        self._goal_down_m = 0.0  # takeoff or RTL altitude, NED down
        self._rtl_phase = "climb"
        self._armed_t = 0.0
        self._has_flown = False
        self._landed_t: float | None = None

    # ----- commands -------------------------------------------------------------------------------
    def arm(self, t: float, state: BodyState) -> CommandResult:
        """COMPONENT_ARM_DISARM(1)."""
        if self.armed:
            return CommandResult.ACCEPTED
        refusal = self._arm_refusal(t, state)
        if refusal:
            self._log(t, f"arming refused: {refusal}")
            return CommandResult.DENIED
        if self.mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.TAKEOFF):
            self._enter(t, state, FlightMode.HOLD, "armed on the ground")
        self.armed, self._armed_t, self._has_flown, self._landed_t = True, t, False, None
        self._log(t, "armed")
        return CommandResult.ACCEPTED

    def _arm_refusal(self, t: float, state: BodyState) -> str:
        if not state.on_ground:
            return "not landed"
        if state.battery_remaining < 0.05:
            return "battery empty"
        if self.mode is FlightMode.OFFBOARD and self.setpoint_age(t) > OFFBOARD_ENGAGE_MAX_AGE_S:
            return "offboard mode without setpoints"
        return ""

    def disarm(self, t: float, state: BodyState, force: bool = False) -> CommandResult:
        """COMPONENT_ARM_DISARM(0); in the air only with force (param2 21196)."""
        if not self.armed:
            return CommandResult.ACCEPTED
        if not state.on_ground and not force:
            self._log(t, "disarming refused: in air (use force)")
            return CommandResult.DENIED
        self._disarm(t, "disarmed" + (" (forced)" if force else ""))
        return CommandResult.ACCEPTED

    def set_mode(self, t: float, state: BodyState, mode: FlightMode) -> CommandResult:
        """DO_SET_MODE; offboard needs a setpoint younger than 0.5 s."""
        if mode is FlightMode.TAKEOFF:
            return self.takeoff(t, state, None)
        if mode is FlightMode.OFFBOARD and self.setpoint_age(t) > OFFBOARD_ENGAGE_MAX_AGE_S:
            self._log(t, "offboard refused: no recent setpoint")
            return CommandResult.DENIED
        if mode is not self.mode:
            self._enter(t, state, mode, "commanded")
        return CommandResult.ACCEPTED

    def takeoff(self, t: float, state: BodyState, altitude_m: float | None) -> CommandResult:
        """NAV_TAKEOFF to ``altitude_m`` above home (None: MIS_TAKEOFF_ALT)."""
        alt = self.params["MIS_TAKEOFF_ALT"] if altitude_m is None else altitude_m
        if not self.armed:
            self._log(t, "takeoff refused: disarmed")
            return CommandResult.DENIED
        if not math.isfinite(alt) or alt <= 0.0:
            self._log(t, f"takeoff refused: altitude {alt}")
            return CommandResult.DENIED
        self._goal_down_m = -alt
        self._enter(t, state, FlightMode.TAKEOFF, f"to {alt:.1f} m")
        return CommandResult.ACCEPTED

    def offboard_setpoint(self, t: float, setpoint: Setpoint) -> None:
        """Store the latest offboard setpoint (already in local NED)."""
        self.setpoint, self.setpoint_t = setpoint, t

    def setpoint_age(self, t: float) -> float:
        """Seconds since the last offboard setpoint (inf if none)."""
        return t - self.setpoint_t

    # ----- each physics step ----------------------------------------------------------------------
    def update(self, t: float, state: BodyState) -> Target:
        """Apply failsafes and mode transitions; returns what the vehicle flies for the next step."""
        if not self.armed:
            return Target(yaw_rate_deg_s=0.0, motors_on=False)
        self._auto_disarm(t, state)
        self._failsafes(t, state)
        if not self.armed:
            return Target(yaw_rate_deg_s=0.0, motors_on=False)
        if self.mode is FlightMode.OFFBOARD:
            return self._offboard_target(state)
        if self.mode is FlightMode.TAKEOFF:
            return self._takeoff_target(t, state)
        if self.mode is FlightMode.LAND:
            return self._land_target(state, self._hold[0])
        if self.mode is FlightMode.RTL:
            return self._rtl_target(t, state)
        return self._position_target(state, self._hold[0], self._hold[1], self.params["MPC_XY_CRUISE"])

    def landed_state(self, state: BodyState) -> LandedState:
        """MAV_LANDED_STATE as PX4's land detector reports it."""
        if state.on_ground:
            return LandedState.ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_phase == "land"):
            return LandedState.LANDING
        return LandedState.IN_AIR

    def _auto_disarm(self, t: float, state: BodyState) -> None:
        if not state.on_ground:
            self._has_flown, self._landed_t = True, None
            return
        if self._landed_t is None:
            self._landed_t = t
        if self._has_flown:
            delay, why = self.params["COM_DISARM_LAND"], "auto-disarmed after landing"
            since = self._landed_t
        else:
            delay, why = self.params["COM_DISARM_PRFLT"], "auto-disarmed: no takeoff"
            since = self._armed_t
        if delay >= 0.0 and t - since >= delay:
            self._disarm(t, why)

    def _failsafes(self, t: float, state: BodyState) -> None:
        loss_t = self.params["COM_OF_LOSS_T"]
        if self.mode is FlightMode.OFFBOARD and self.setpoint_age(t) > loss_t:
            action = {3: FlightMode.RTL, 4: FlightMode.LAND}.get(
                int(self.params["COM_OBL_RC_ACT"]), FlightMode.HOLD
            )
            self._enter(t, state, action, f"failsafe: offboard setpoints lost for {loss_t:g} s")
        if self.mode in (FlightMode.RTL, FlightMode.LAND, FlightMode.HOLD) or state.on_ground:
            return
        n, e, d = state.position_ned_m
        max_hor, max_ver = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        if (max_hor > 0.0 and math.hypot(n, e) > max_hor) or (max_ver > 0.0 and -d > max_ver):
            self._enter(t, state, FlightMode.HOLD, "geofence breached")

    def _disarm(self, t: float, why: str) -> None:
        self.armed, self._landed_t = False, None
        self._log(t, why)

    def _enter(self, t: float, state: BodyState, mode: FlightMode, why: str) -> None:
        """Switch mode; Hold-like modes hold the stopping point, land and takeoff the current x/y."""
        n, e, d = state.position_ned_m
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            n, e, d = self._stopping_point(state)
        self._hold = ((n, e, d), state.yaw_deg)
        self._rtl_phase = "climb"
        if mode is FlightMode.RTL:
            self._goal_down_m = min(d, -self.params["RTL_RETURN_ALT"])
        old, self.mode = self.mode, mode
        self._log(t, f"mode {old.name} -> {mode.name} ({why})")

    def _stopping_point(self, state: BodyState) -> Vec3:
        """Where the vehicle stops braking at MPC_ACC_HOR (NED, m)."""
        acc = max(self.params["MPC_ACC_HOR"], 0.1)
        p, v = state.position_ned_m, state.velocity_ned_m_s
        return tuple(pi + vi * abs(vi) / (2.0 * acc) for pi, vi in zip(p, v, strict=True))  # type: ignore[return-value]

    # ----- targets ------------------------------------------------------------------------------
    def _position_target(self, state: BodyState, goal: Vec3, yaw_deg: float, xy_speed: float) -> Target:
        p = state.position_ned_m
        vn, ve = _clamp_norm2(
            _POS_GAIN_PER_S * (goal[0] - p[0]), _POS_GAIN_PER_S * (goal[1] - p[1]), xy_speed
        )
        vd = _ALT_GAIN_PER_S * (goal[2] - p[2])
        vd = min(max(vd, -self.params["MPC_Z_V_AUTO_UP"]), self.params["MPC_Z_V_AUTO_DN"])
        return Target((vn, ve, vd), yaw_deg=yaw_deg, yaw_rate_deg_s=None)

    def _takeoff_target(self, t: float, state: BodyState) -> Target:
        (n, e, _), yaw = self._hold
        goal = (n, e, self._goal_down_m)
        if abs(state.position_ned_m[2] - self._goal_down_m) < _REACHED_M:
            self._enter(t, state, FlightMode.HOLD, "takeoff altitude reached")
            self._hold = (goal, yaw)
        target = self._position_target(state, goal, yaw, self.params["MPC_XY_CRUISE"])
        vd = max(target.velocity_ned_m_s[2], -self.params["MPC_TKO_SPEED"])
        return Target((*target.velocity_ned_m_s[:2], vd), yaw_deg=yaw, yaw_rate_deg_s=None)

    def _land_target(self, state: BodyState, over: Vec3) -> Target:
        height = -state.position_ned_m[2]
        alt1, alt2 = self.params["MPC_LAND_ALT1"], self.params["MPC_LAND_ALT2"]
        slow, fast = self.params["MPC_LAND_SPEED"], self.params["MPC_Z_V_AUTO_DN"]
        if height <= alt2 or alt1 <= alt2:
            speed = slow
        else:
            speed = slow + (fast - slow) * min(1.0, (height - alt2) / (alt1 - alt2))
        target = self._position_target(state, (over[0], over[1], 0.0), self._hold[1], 1.0)
        return Target((*target.velocity_ned_m_s[:2], speed), yaw_deg=self._hold[1], yaw_rate_deg_s=None)

    def _rtl_target(self, t: float, state: BodyState) -> Target:
        (n, e, _), yaw = self._hold
        p = state.position_ned_m
        if self._rtl_phase == "climb":
            if p[2] - self._goal_down_m < _REACHED_M:
                self._rtl_phase = "return"
                self._log(t, "RTL: return altitude reached, flying home")
            return self._position_target(state, (n, e, self._goal_down_m), yaw, self.params["MPC_XY_CRUISE"])
        if self._rtl_phase == "return":
            if math.hypot(p[0], p[1]) < 2.0 * _REACHED_M:
                self._rtl_phase = "land"
                self._log(t, "RTL: over home, landing")
            goal = (0.0, 0.0, self._goal_down_m)
            return self._position_target(state, goal, yaw, self.params["MPC_XY_CRUISE"])
        return self._land_target(state, (0.0, 0.0, 0.0))

    def _offboard_target(self, state: BodyState) -> Target:
        sp = self.setpoint or Setpoint()
        p = state.position_ned_m
        v: list[float] = []
        for axis in range(3):
            ff = sp.velocity_ned_m_s[axis] or 0.0
            goal = sp.position_ned_m[axis]
            v.append(ff + (_POS_GAIN_PER_S * (goal - p[axis]) if goal is not None else 0.0))
        yaw_rate = sp.yaw_rate_deg_s
        if sp.yaw_deg is None and yaw_rate is None:
            yaw_rate = 0.0
        return Target((v[0], v[1], v[2]), yaw_deg=sp.yaw_deg, yaw_rate_deg_s=yaw_rate)
