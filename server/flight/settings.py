"""The flight settings (the `flight` section of server.settings.Settings): owned by the flight layer that
uses them, composed into the app's settings by server/settings.py."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator


class FlightSettings(BaseModel):
    """Servo gains, limits, watchdog and geofence."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    max_horizontal_m_s: float = Field(default=2.0, gt=0.0, le=15.0)
    max_vertical_m_s: float = Field(default=1.0, gt=0.0, le=5.0)
    max_yawspeed_deg_s: float = Field(default=45.0, gt=0.0, le=180.0)
    stale_after_s: float = Field(default=0.3, gt=0.0, le=2.0)
    hold_after_s: float = Field(default=5.0, gt=0.0, le=60.0)  # > a 1-2 s occlusion + one re-detection round
    geofence_radius_m: float = Field(default=50.0, gt=0.0, le=1000.0)
    min_alt_m: float = Field(default=1.0, ge=0.0, le=100.0)
    max_alt_m: float = Field(default=30.0, gt=0.0, le=120.0)
    takeoff_alt_m: float = Field(default=5.0, gt=0.5, le=120.0)
    max_horizontal_accel_m_s2: float = Field(default=2.0, gt=0.0, le=10.0)
    max_vertical_accel_m_s2: float = Field(default=1.0, gt=0.0, le=5.0)
    max_yaw_accel_deg_s2: float = Field(default=90.0, gt=0.0, le=720.0)
    setpoint_rate_hz: float = Field(default=25.0, ge=20.0, le=100.0)
    geofence_margin_m: float = Field(default=1.5, ge=0.0, le=50.0)
    link_timeout_s: float = Field(default=3.0, gt=0.0, le=30.0)
    servo_mode: str = Field(default="P", pattern="^(P|PID)$")
    servo_k_x: float = Field(default=4.0, ge=0.0, le=20.0)
    servo_k_y: float = Field(default=4.0, ge=0.0, le=20.0)
    servo_k_z: float = Field(default=0.5, ge=0.0, le=10.0)
    servo_yaw_k: float = Field(default=0.0, ge=0.0, le=5.0)
    servo_deadband: float = Field(default=0.01, ge=0.0, le=0.2)
    servo_filter: str = Field(default="default", pattern="^(default|paper|none)$")
    # The optical axis' pitch from the body's forward axis: -90 straight down (the default), 0 forward-looking
    # (tar-sim's camera tilt_deg and the 3D view use the same convention).
    camera_pitch_deg: float = Field(default=-90.0, ge=-90.0, le=0.0)
    camera_hfov_deg: float = Field(default=70.0, gt=5.0, lt=170.0)
    # Level the target's image position by the vehicle's roll and pitch before the servo (a body-fixed
    # camera; turn off for a stabilised gimbal): see server/flight/attitude.py.
    attitude_compensation: bool = True
    # Cap the acceleration per direction so the tilt keeps the target's box inside a body-fixed camera's
    # frame (server/flight/view_keeping.py); turn off for a stabilised gimbal.
    keep_in_view: bool = True

    @model_validator(mode="before")
    @classmethod
    def _tilt_is_the_old_name(cls, data: Any) -> Any:
        """`camera_tilt_deg` (0 = down, 90 = forward), the name and convention before camera_pitch_deg, is
        read as camera_pitch_deg = camera_tilt_deg - 90 (old configs keep working)."""
        if not isinstance(data, dict) or "camera_tilt_deg" not in data:
            return data
        data = dict(data)
        tilt = data.pop("camera_tilt_deg")
        if "camera_pitch_deg" in data:
            raise ValueError(
                "give camera_pitch_deg alone: camera_tilt_deg is its old name (pitch = tilt - 90)"
            )
        try:
            data["camera_pitch_deg"] = float(tilt) - 90.0
        except (TypeError, ValueError):
            raise ValueError("camera_tilt_deg (the old name of camera_pitch_deg) must be a number") from None
        return data

    def model_post_init(self, context: Any, /) -> None:
        """Refuse an empty altitude band and a takeoff altitude outside it."""
        # the messages name the fields, never their values (the API's errors never echo input)
        if self.min_alt_m >= self.max_alt_m:
            raise ValueError("min_alt_m must be below max_alt_m")
        if not self.min_alt_m <= self.takeoff_alt_m <= self.max_alt_m:
            raise ValueError("takeoff_alt_m must lie within min_alt_m..max_alt_m (the geofence)")
        if self.hold_after_s <= self.stale_after_s:
            raise ValueError("hold_after_s must exceed stale_after_s")
