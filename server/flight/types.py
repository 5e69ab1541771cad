"""Typed values of the flight side.

Frames: local NED (north, east, down; metres) from the vehicle's home/origin; body FRD (forward, right,
down). Yaw in degrees (0 = north, clockwise positive), yaw rate in deg/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


class FlightError(Exception):
    """A flight operation failed or was refused. The message is one clear line."""


@dataclass(frozen=True)
class VelocityCommand:
    """A body-frame velocity + yaw-rate setpoint (MAVSDK VelocityBodyYawspeed units)."""

    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yawspeed_deg_s: float = 0.0

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v) for v in (self.forward_m_s, self.right_m_s, self.down_m_s, self.yawspeed_deg_s)
        )

    def validate(self) -> None:
        """Raise FlightError for NaN/inf components (never sent to a vehicle)."""
        if not self.is_finite():
            raise FlightError(f"refusing non-finite velocity command {self}")

    @property
    def horizontal_m_s(self) -> float:
        return math.hypot(self.forward_m_s, self.right_m_s)


ZERO_VELOCITY = VelocityCommand()


@dataclass(frozen=True)
class PositionNed:
    """Local NED position, metres."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0


@dataclass(frozen=True)
class Telemetry:
    """One snapshot of the vehicle's state (all fields from the latest message of each stream).

    Attributes:
        connected: MAVLink heartbeats heard recently.
        position_ned / velocity_ned_m_s: local NED, m and m/s.
        yaw_deg / roll_deg / pitch_deg: attitude, degrees.
        relative_alt_m: height above home, m (positive up).
        flight_mode: MAVSDK flight mode name, e.g. "HOLD", "OFFBOARD", "TAKEOFF".
        health_ok: MAVSDK's is_armable + local position ok.
        battery_pct: remaining battery 0..100, or None if unknown.
        gps_fix / gps_satellites: GPS info.
        t_monotonic: time.monotonic() of the newest update.
        heartbeat_age_s: seconds since the last HEARTBEAT (inf before the first).
        landed_state: MAVSDK landed state name, e.g. "ON_GROUND", "IN_AIR", "LANDING".
        battery_voltage_v: battery voltage, V, or None if unknown.
        global_position: (latitude deg, longitude deg, altitude AMSL m) of the vehicle; None before the
            vehicle has sent it.
    """

    connected: bool = False
    armed: bool = False
    in_air: bool = False
    flight_mode: str = "UNKNOWN"
    position_ned: PositionNed = field(default_factory=PositionNed)
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    relative_alt_m: float = 0.0
    health_ok: bool = False
    local_position_ok: bool = False
    home_ok: bool = False
    battery_pct: float | None = None
    gps_fix: str = "NO_GPS"
    gps_satellites: int = 0
    t_monotonic: float = 0.0
    heartbeat_age_s: float = math.inf
    landed_state: str = "UNKNOWN"
    global_position: tuple[float, float, float] | None = None
    battery_voltage_v: float | None = None


@dataclass(frozen=True)
class NedVelocityCommand:
    """A local-NED velocity + absolute yaw setpoint (MAVSDK VelocityNedYaw units: m/s, degrees)."""

    north_m_s: float = 0.0
    east_m_s: float = 0.0
    down_m_s: float = 0.0
    yaw_deg: float = 0.0

    def validate(self) -> None:
        """Raise FlightError for NaN/inf components (never sent to a vehicle)."""
        if not all(math.isfinite(v) for v in (self.north_m_s, self.east_m_s, self.down_m_s, self.yaw_deg)):
            raise FlightError(f"refusing non-finite velocity command {self}")
