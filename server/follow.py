"""Frame -> velocity command: the follow controller, owned by the vision thread.

For each processed frame it takes the target's box (the tracker's while TRACKING, or the truth stream's
box in the oracle mode), levels it by the vehicle's attitude, runs the servo (server.flight.servo) and
bounds the acceleration so the target stays in view (server.flight.view_keeping). The servo lives on the
vision thread alone: other threads (a settings change, an engage on the flight loop) post a rebuild or a
reset that the next frame adopts, so the servo is never used and replaced at once.

Pixels: the box XYXY on the frame; the command is body-frame m/s and deg/s (server.flight.types).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from server.factory import build_servo
from server.flight.types import Telemetry, VelocityCommand
from server.flight.view_keeping import ViewBounds, view_accel_bounds
from server.pipeline.types import Box, TrackStatus
from server.settings import Settings
from server.truth import TruthReceiver
from server.vision_loop import VisionOutput

Submit = Callable[[VelocityCommand, float, ViewBounds | None], None]


class FollowController:
    """Turns each frame's target box into a velocity command for `submit` (called on the vision thread).

    Args:
        settings: the flight section's gains, limits and camera model are used.
        perception: "pipeline" (the tracker's box) or "oracle" (the truth stream's target box).
        truth: the truth stream (the oracle's boxes); its records older than flight.stale_after_s are
            not followed.
        submit: gets (command, the frame's receive time on the monotonic clock in s, view bounds or None).
    """

    def __init__(self, settings: Settings, perception: str, truth: TruthReceiver, submit: Submit) -> None:
        self._settings = settings
        self._perception = perception
        self._truth = truth
        self._submit = submit
        self._servo = build_servo(settings)
        self._next: Settings | None = None  # posted by another thread, adopted at the next frame
        self._reset = False

    def reconfigure(self, settings: Settings) -> None:
        """New settings (any thread): the next frame rebuilds the servo from them."""
        self._next = settings

    def reset(self) -> None:
        """Forget the target's motion (any thread; e.g. on engage): done at the next frame."""
        self._reset = True

    def on_frame(self, out: VisionOutput, tel: Telemetry) -> VelocityCommand | None:
        """The command for this frame, submitted; None (and the servo reset) when no target is followed."""
        pending, self._next = self._next, None
        if pending is not None:
            self._settings, self._servo = pending, build_servo(pending)
        if self._reset:
            self._reset = False
            self._servo.reset()
        box = self.target_box(out)
        if box is None:
            self._servo.reset()
            return None
        f = self._settings.flight
        size = (out.frame.width, out.frame.height)
        xyxy = box.as_tuple()
        stamp = out.frame.received_monotonic
        attitude = (tel.roll_deg, tel.pitch_deg) if f.attitude_compensation else None
        cmd = self._servo.update(xyxy, size, stamp, tel.relative_alt_m, attitude)
        view = None
        if f.keep_in_view and all(math.isfinite(a) for a in (tel.roll_deg, tel.pitch_deg)):
            view = view_accel_bounds(
                xyxy, size, f.camera_hfov_deg, f.camera_pitch_deg, (tel.roll_deg, tel.pitch_deg)
            )
        self._submit(cmd, stamp, view)
        return cmd

    def target_box(self, out: VisionOutput) -> Box | None:
        """The box to follow on this frame: the tracker's while TRACKING, or the oracle's fresh truth."""
        if self._perception == "oracle":
            rec, age = self._truth.latest, self._truth.age_s()
            fresh = age is not None and age < self._settings.flight.stale_after_s
            if rec and rec.get("visible") and rec.get("target_box") and fresh:
                return Box(*rec["target_box"])
            return None
        tr = out.track
        return tr.box if tr is not None and tr.state is TrackStatus.TRACKING else None
