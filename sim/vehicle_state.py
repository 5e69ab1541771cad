"""A consistent snapshot of the simulated vehicle (sim.vehicle.SimVehicle.state()), which its telemetry
(sim.messages) and the renderer's camera pose (sim.cli) are built from. Frames: local NED metres from home,
yaw degrees clockwise from north.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleState:
    """A consistent snapshot of the simulated vehicle.

    Attributes:
        t_s: seconds since start (also MAVLink time_boot_ms / 1000).
        position_ned_m / velocity_ned_m_s: local NED from home, m and m/s.
        yaw_deg (0 = north, clockwise), yaw_rate_deg_s, roll_deg, pitch_deg: attitude.
        armed, mode (FlightMode name, e.g. "OFFBOARD"), custom_mode (HEARTBEAT value).
        in_air, landed_state ("ON_GROUND", "IN_AIR", "TAKEOFF", "LANDING"), landed_state_id (MAVLink).
        battery_remaining (0..1), battery_voltage_v.
        last_setpoint_age_s: seconds since the last offboard setpoint (inf if none).
        wind_ned_m_s: the wind acting now, NED m/s.
    """

    t_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    yaw_deg: float
    yaw_rate_deg_s: float
    roll_deg: float
    pitch_deg: float
    armed: bool
    mode: str
    custom_mode: int
    in_air: bool
    landed_state: str
    landed_state_id: int
    battery_remaining: float
    battery_voltage_v: float
    last_setpoint_age_s: float
    wind_ned_m_s: tuple[float, float, float]
