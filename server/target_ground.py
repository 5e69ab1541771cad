"""The tracked target's position on the ground, for the GCS: each processed frame's box with the vehicle's
telemetry of that moment through server.flight.ground_target's filter.

Published in /api/status (`target_ground`), the run's track.csv (gn, ge, gvn, gve, g_sigma), the 3D view
and the MAVLink camera's CAMERA_TRACKING_GEO_STATUS. Frames: local NED metres from home, the ground at
down = 0 (flat ground at home's level).
"""

from __future__ import annotations

import math
import threading
import time
from typing import TYPE_CHECKING, Any

from server.flight.ground_target import GroundEstimate, GroundTracker
from server.pipeline.types import TrackStatus

if TYPE_CHECKING:
    from server.flight.types import Telemetry
    from server.settings import FlightSettings
    from server.vision_loop import VisionOutput

FRESH_S = 0.5  # an estimate not updated for this long is not the target's position now (no box since)


class TargetGround:
    """The filter fed with tracked frames (the vision thread); reset when the target is cleared or a new
    query is given (any thread); read by the publish loop and the camera component (their threads).

    Args:
        flight: the camera model (`camera_hfov_deg`, `camera_pitch_deg`).
    """

    def __init__(self, flight: FlightSettings) -> None:
        self.flight = flight
        self.tracker = GroundTracker()
        self._lock = threading.Lock()
        # (time.monotonic() when a frame last updated it, that estimate): read and replaced whole
        self._fresh: tuple[float, GroundEstimate] | None = None

    def reset(self) -> None:
        """Forget the target (a new query: its first point must not be blended with the old one's)."""
        with self._lock:
            self.tracker.reset()
            self._fresh = None

    def update(self, out: VisionOutput, tel: Telemetry) -> GroundEstimate | None:
        """Measure the frame's box (state tracking only) and return the estimate when this frame updated
        it, else None."""
        tr = out.track
        if tr is None or tr.state is TrackStatus.IDLE:
            self.reset()
            return None
        if tr.state is not TrackStatus.TRACKING or tr.box is None or not tel.connected:
            return None
        p = tel.position_ned
        attitude = (tel.roll_deg, tel.pitch_deg, tel.yaw_deg)
        drone = (p.north_m, p.east_m, p.down_m)
        if not all(math.isfinite(v) for v in (*attitude, *drone)):
            return None
        f, size, box = self.flight, (out.frame.width, out.frame.height), tr.box.as_tuple()
        with self._lock:
            before = self.tracker.latest
            est = self.tracker.update(
                out.frame.received_monotonic,
                box,
                size,
                f.camera_hfov_deg,
                f.camera_pitch_deg,
                *attitude,
                drone,
            )
            if est is None or est is before:
                return None
            self._fresh = (time.monotonic(), est)  # fresh from when it was computed, however late its frame
        return est

    def _fresh_at(self, now: float) -> tuple[float, GroundEstimate] | None:
        """(when, estimate) while it is fresh: updated within FRESH_S of `now` (time.monotonic())."""
        fresh = self._fresh  # read once: the vision thread replaces it whole
        return fresh if fresh is not None and now - fresh[0] <= FRESH_S else None

    def current(self, now: float) -> GroundEstimate | None:
        """The latest estimate while it is fresh (see _fresh_at), else None."""
        fresh = self._fresh_at(now)
        return fresh[1] if fresh is not None else None

    def status(self, now: float, truth_ne: tuple[float, float] | None) -> dict[str, Any] | None:
        """/api/status's `target_ground`: n, e, vn, ve, sigma_m, age_s, and error_m against the truth's
        target position when the simulator or mocap gives one; None without a fresh estimate."""
        fresh = self._fresh_at(now)
        if fresh is None:
            return None
        at, est = fresh
        out: dict[str, Any] = {**est.as_dict(), "age_s": round(now - at, 3)}
        out.pop("t", None)
        if truth_ne is not None:
            out["error_m"] = round(math.dist((est.north_m, est.east_m), truth_ne), 3)
        return out


def track_columns(est: GroundEstimate | None) -> dict[str, float | None]:
    """track.csv's ground columns for one frame (blank when the frame did not update the estimate)."""
    if est is None:
        return dict.fromkeys(("gn", "ge", "gvn", "gve", "g_sigma"))
    return {"gn": est.north_m, "ge": est.east_m, "gvn": est.vn_mps, "gve": est.ve_mps, "g_sigma": est.sigma_m}
