"""The tracked target's position on the ground, for the GCS: each processed frame's box with the vehicle's
telemetry of that moment through server.flight.ground_target's filter.

Published in /api/status (`target_ground`), the run's track.csv (gn, ge, gvn, gve, g_sigma), the 3D view
and the MAVLink camera's CAMERA_TRACKING_GEO_STATUS. Frames: local NED metres from home, the ground at
down = 0 (flat ground at home's level).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from server.flight.ground_target import GroundEstimate, GroundTracker
from server.pipeline.types import TrackStatus

if TYPE_CHECKING:
    from server.flight.types import Telemetry
    from server.settings import FlightSettings
    from server.vision_loop import VisionOutput

FRESH_S = 0.5  # an estimate not updated for this long is not the target's position now (no box since)


class TargetGround:
    """The filter fed with tracked frames; reset when the target is cleared.

    Args:
        flight: the camera model (`camera_hfov_deg`, `camera_tilt_deg`).
    """

    def __init__(self, flight: FlightSettings) -> None:
        self.flight = flight
        self.tracker = GroundTracker()
        self.updated_at: float | None = None  # time.monotonic() of the last frame that measured it

    def update(self, out: VisionOutput, tel: Telemetry) -> GroundEstimate | None:
        """Measure the frame's box (state tracking only) and return the estimate when this frame updated
        it, else None."""
        tr = out.track
        if tr is None or tr.state is TrackStatus.IDLE:
            self.tracker.reset()
            self.updated_at = None
            return None
        if tr.state is not TrackStatus.TRACKING or tr.box is None or not tel.connected:
            return None
        p = tel.position_ned
        if not all(math.isfinite(v) for v in (tel.roll_deg, tel.pitch_deg, tel.yaw_deg, p.down_m)):
            return None
        t = out.frame.received_monotonic
        before = self.tracker.latest
        f, size = self.flight, (out.frame.width, out.frame.height)
        attitude = (tel.roll_deg, tel.pitch_deg, tel.yaw_deg)
        box = tuple(tr.box.as_list())
        drone = (p.north_m, p.east_m, p.down_m)
        est = self.tracker.update(t, box, size, f.camera_hfov_deg, f.camera_tilt_deg, *attitude, drone)
        if est is None or est is before:
            return None
        self.updated_at = t
        return est

    def current(self, now: float) -> GroundEstimate | None:
        """The latest estimate while it is fresh (updated within FRESH_S of `now`, time.monotonic())."""
        if self.updated_at is None or now - self.updated_at > FRESH_S:
            return None
        return self.tracker.latest

    def status(self, now: float, truth_ne: tuple[float, float] | None) -> dict[str, Any] | None:
        """/api/status's `target_ground`: n, e, vn, ve, sigma_m, age_s, and error_m against the truth's
        target position when the simulator or mocap gives one; None without a fresh estimate."""
        est = self.current(now)
        if est is None or self.updated_at is None:
            return None
        out: dict[str, Any] = {**est.as_dict(), "age_s": round(now - self.updated_at, 3)}
        out.pop("t", None)
        if truth_ne is not None:
            out["error_m"] = round(math.dist((est.north_m, est.east_m), truth_ne), 3)
        return out


def track_columns(est: GroundEstimate | None) -> dict[str, float | None]:
    """track.csv's ground columns for one frame (blank when the frame did not update the estimate)."""
    if est is None:
        return dict.fromkeys(("gn", "ge", "gvn", "gve", "g_sigma"))
    return {"gn": est.north_m, "ge": est.east_m, "gvn": est.vn_mps, "gve": est.ve_mps, "g_sigma": est.sigma_m}
