"""MAVLink messages a PX4 multicopter sends, built from a ``VehicleState`` snapshot.

Units on the wire follow MAVLink: degE7, mm, cm/s, cdeg, rad, mV, cA. Local NED metres come from the
vehicle; global positions are a flat-earth offset from home (fine over a few kilometres).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

if TYPE_CHECKING:
    from sim.vehicle_state import VehicleState

EARTH_RADIUS_M = 6378137.0
_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
)
_PRESENT_HEALTHY = _SENSORS | mavlink2.MAV_SYS_STATUS_GEOFENCE  # a fence exists and is not breached
_CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 release, PX4's encoding
CELLS = 4
CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.5
HOVER_CURRENT_A = 15.0


def ned_to_global(home: tuple[float, float, float], ned_m: tuple[float, float, float]) -> tuple[float, ...]:
    """(lat_deg, lon_deg, alt_amsl_m) of a local NED point, home = (lat_deg, lon_deg, alt_amsl_m)."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(ned_m[0] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(ned_m[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 - ned_m[2]


def euler_to_quaternion(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, ...]:
    """(w, x, y, z) of the ZYX (yaw, pitch, roll) rotation body FRD -> NED."""
    cr, sr = math.cos(math.radians(roll_deg) / 2), math.sin(math.radians(roll_deg) / 2)
    cp, sp = math.cos(math.radians(pitch_deg) / 2), math.sin(math.radians(pitch_deg) / 2)
    cy, sy = math.cos(math.radians(yaw_deg) / 2), math.sin(math.radians(yaw_deg) / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def battery_voltage_v(remaining: float) -> float:
    """Pack voltage of a 4S LiPo, linear in the remaining charge (0..1)."""
    return CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * remaining)


class Encoder:
    """Builds each telemetry message of a ``VehicleState`` (``mav`` is a pymavlink MAVLink object)."""

    def __init__(self, mav: mavlink2.MAVLink, home: tuple[float, float, float]) -> None:
        self.mav = mav
        self.home = home
        self.by_id: dict[int, Callable[[VehicleState], mavlink2.MAVLink_message]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            mavlink2.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def heartbeat(self, s: VehicleState) -> mavlink2.MAVLink_message:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED * s.armed)
        status = mavlink2.MAV_STATE_ACTIVE if s.armed else mavlink2.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base, s.custom_mode, status
        )

    def sys_status(self, s: VehicleState) -> mavlink2.MAVLink_message:
        volts = battery_voltage_v(s.battery_remaining)
        current = HOVER_CURRENT_A if s.armed else 0.5
        return self.mav.sys_status_encode(
            _PRESENT_HEALTHY, _SENSORS, _PRESENT_HEALTHY, 200, int(volts * 1000), int(current * 100),
            round(s.battery_remaining * 100), 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def extended_sys_state(self, s: VehicleState) -> mavlink2.MAVLink_message:
        return self.mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, s.landed_state_id)

    def local_position_ned(self, s: VehicleState) -> mavlink2.MAVLink_message:
        return self.mav.local_position_ned_encode(_ms(s), *s.position_ned_m, *s.velocity_ned_m_s)

    def attitude(self, s: VehicleState) -> mavlink2.MAVLink_message:
        yaw = math.radians(s.yaw_deg)
        return self.mav.attitude_encode(
            _ms(s), math.radians(s.roll_deg), math.radians(s.pitch_deg), yaw, 0.0, 0.0,
            math.radians(s.yaw_rate_deg_s),
        )  # fmt: skip

    def attitude_quaternion(self, s: VehicleState) -> mavlink2.MAVLink_message:
        q = euler_to_quaternion(s.roll_deg, s.pitch_deg, s.yaw_deg)
        return self.mav.attitude_quaternion_encode(_ms(s), *q, 0.0, 0.0, math.radians(s.yaw_rate_deg_s))

    def global_position_int(self, s: VehicleState) -> mavlink2.MAVLink_message:
        lat, lon, alt = ned_to_global(self.home, s.position_ned_m)
        vn, ve, vd = (round(v * 100) for v in s.velocity_ned_m_s)
        return self.mav.global_position_int_encode(
            _ms(s), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round(-s.position_ned_m[2] * 1000), vn, ve, vd, round(s.yaw_deg % 360 * 100),
        )  # fmt: skip

    def gps_raw_int(self, s: VehicleState) -> mavlink2.MAVLink_message:
        lat, lon, alt = ned_to_global(self.home, s.position_ned_m)
        vn, ve, _ = s.velocity_ned_m_s
        cog = round(math.degrees(math.atan2(ve, vn)) % 360 * 100) % 36000
        return self.mav.gps_raw_int_encode(
            int(s.t_s * 1e6), mavlink2.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000), 80, 120, round(math.hypot(vn, ve) * 100), cog, 14,
        )  # fmt: skip

    def vfr_hud(self, s: VehicleState) -> mavlink2.MAVLink_message:
        vn, ve, vd = s.velocity_ned_m_s
        speed = math.hypot(vn, ve)
        alt = self.home[2] - s.position_ned_m[2]
        return self.mav.vfr_hud_encode(speed, speed, int(s.yaw_deg % 360), 50 * s.armed, alt, -vd)

    def battery_status(self, s: VehicleState) -> mavlink2.MAVLink_message:
        cell_mv = int(battery_voltage_v(s.battery_remaining) / CELLS * 1000)
        voltages = [cell_mv] * CELLS + [65535] * (10 - CELLS)
        current = HOVER_CURRENT_A if s.armed else 0.5
        return self.mav.battery_status_encode(
            0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
            int(current * 100), -1, -1, round(s.battery_remaining * 100),
        )  # fmt: skip

    def home_position(self, s: VehicleState) -> mavlink2.MAVLink_message:
        lat, lon, alt = self.home
        return self.mav.home_position_encode(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(s.t_s * 1e6),
        )  # fmt: skip

    def autopilot_version(self, s: VehicleState) -> mavlink2.MAVLink_message:
        return self.mav.autopilot_version_encode(
            _CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 1,
        )  # fmt: skip

    def param_value(self, name: str, value: float, index: int, count: int) -> mavlink2.MAVLink_message:
        return self.mav.param_value_encode(name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32, count, index)

    def command_ack(self, command: int, result: int, sysid: int, compid: int) -> mavlink2.MAVLink_message:
        return self.mav.command_ack_encode(command, result, 0, 0, sysid, compid)


def _ms(s: VehicleState) -> int:
    return int(s.t_s * 1000) & 0xFFFFFFFF
