"""Visual servoing: the target's image position -> a body-frame velocity + yaw-rate command (the paper's
vision node).

Direction vector (TAR report): d = [x/W - 0.5, -(y/H - 0.5), theta] with (x, y) the box centre in pixels, so
d_x > 0 when the target is right of centre and d_y > 0 when it is above centre (both in [-0.5, 0.5]).
theta = -atan(dx/dy) in degrees, where (dx, dy) is the target's motion in the image: the box centre now minus
the oldest centre kept within `motion_window_s` (pixels, x right, y down). A target moving straight up the
image (forward, for a down-looking camera) gives theta = 0; up and to the right gives theta > 0 (yaw right).
Guards: motion shorter than `min_motion_frac` of the frame diagonal gives theta = 0 (no heading from noise);
dy = 0 takes the limit dy -> 0- (sideways motion), theta = +-90 deg with the sign of dx.
A third error channel d_z is optional: altitude keeping (altitude - target altitude, m; vertical) or
apparent-size keeping ((target size - size) / target size, size = sqrt(box area / frame area); along the
optical axis).

Control: "P" as in the paper, u = [Kx d_x, Ky d_y, Kz d_z, yaw_K theta]; "PID" (the paper's future work) adds
an integral with anti-windup (clamped, and frozen while the output saturates in the same direction) and a
derivative of the filtered error. A deadband zeroes small errors. The error vector is smoothed online by a
causal IIR filter (server.flight.filters) that is reset when the target is lost.

Mapping to the body frame (FRD) for a camera whose optical axis is pitched `camera_pitch_deg` from the
body's forward axis (-90 = down-looking: image up = forward, image right = right; 0 = forward-looking: image
up = up); with a = camera_pitch_deg + 90, the axis' angle from straight down: image right -> right, image
up -> (cos a, 0, -sin a), optical axis -> (sin a, 0, cos a).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal

import numpy as np

from server.flight.attitude import body_from_camera, level_pixel
from server.flight.filters import IirFilter, make_filter
from server.flight.offboard import Limits
from server.flight.types import ZERO_VELOCITY, FlightError, VelocityCommand

Box = tuple[float, float, float, float]


def heading_deg(dx: float, dy: float, min_motion: float = 0.0) -> float:
    """The paper's heading theta = -atan(dx / dy) in degrees, guarded.

    Args:
        dx, dy: the target's image motion, pixels (x right, y down).
        min_motion: motions shorter than this (pixels) give 0.

    Returns:
        theta in degrees, in [-90, 90].
    """
    if math.hypot(dx, dy) <= min_motion or (dx == 0.0 and dy == 0.0):
        return 0.0
    if abs(dy) < 1e-9:
        return math.copysign(90.0, dx)
    return -math.degrees(math.atan(dx / dy))


def image_to_body(
    u_right: float, u_up: float, u_axis: float, camera_pitch_deg: float
) -> tuple[float, float, float]:
    """Map image-plane velocity demands to body FRD for a camera pitched `camera_pitch_deg` (-90 = down).

    Args:
        u_right: demand along image right, m/s.
        u_up: demand along image up, m/s.
        u_axis: demand along the optical axis (towards the scene), m/s.
        camera_pitch_deg: -90 = down-looking, 0 = forward-looking.

    Returns:
        (forward_m_s, right_m_s, down_m_s).
    """
    # the camera's axes: x = image right, y = image down (-up), z = the optical axis
    forward, right, down = body_from_camera(camera_pitch_deg) @ np.array([u_right, -u_up, u_axis])
    return float(forward), float(right), float(down)


class Servo:
    """Image position -> VelocityCommand (P or PID, deadband, causal IIR filter, output limits).

    Args:
        mode: "P" (the paper) or "PID".
        k_x: m/s per unit of d_x (image right -> right).
        k_y: m/s per unit of d_y (image up -> forward for a down-looking camera).
        k_z: m/s per unit of d_z (altitude m, or relative size error).
        yaw_k: deg/s per degree of theta (0 disables heading control).
        ki: integral gains (x, y, z), m/s per unit-second (PID only).
        kd: derivative gains (x, y, z), m/s per unit/s (PID only).
        integral_limit: |integral term| cap, m/s (anti-windup).
        deadband: |d| below this (normalised image units / m / relative size) counts as 0.
        filter_preset: "default", "paper" or "none" (see server.flight.filters); ignored if `coefficients`.
        coefficients: explicit (b, a) for the error filter.
        fs_hz: the rate update() is called at (camera frame rate), for the filter design.
        camera_pitch_deg: the optical axis' pitch from the body's forward axis (-90: straight down).
        camera_hfov_deg: the camera's horizontal field of view (for attitude compensation).
        target_alt_m: keep this altitude (needs altitude_m in update()).
        target_size_frac: keep this apparent size sqrt(box area / frame area).
        motion_window_s: how far back the image motion for theta reaches.
        min_motion_frac: minimum motion (fraction of the frame diagonal) for a heading.
        max_horizontal_m_s / max_vertical_m_s / max_yawspeed_deg_s: output saturation.
    """

    def __init__(
        self,
        *,
        mode: Literal["P", "PID"] = "P",
        k_x: float = 4.0,
        k_y: float = 4.0,
        k_z: float = 0.5,
        yaw_k: float = 0.0,
        ki: tuple[float, float, float] = (1.0, 1.0, 0.0),
        kd: tuple[float, float, float] = (0.3, 0.3, 0.0),
        integral_limit: float = 1.0,
        deadband: float = 0.01,
        filter_preset: str = "default",
        coefficients: tuple[list[float], list[float]] | None = None,
        fs_hz: float = 30.0,
        camera_pitch_deg: float = -90.0,
        camera_hfov_deg: float = 70.0,
        target_alt_m: float | None = None,
        target_size_frac: float | None = None,
        motion_window_s: float = 0.5,
        min_motion_frac: float = 0.01,
        max_horizontal_m_s: float = 2.0,
        max_vertical_m_s: float = 1.0,
        max_yawspeed_deg_s: float = 45.0,
    ) -> None:
        if mode not in ("P", "PID"):
            raise ValueError(f"servo mode must be P or PID, not {mode!r}")
        self.mode = mode
        self.kp = np.array([k_x, k_y, k_z], dtype=np.float64)
        self.yaw_k = yaw_k
        self.ki = np.asarray(ki, dtype=np.float64)
        self.kd = np.asarray(kd, dtype=np.float64)
        self.integral_limit = integral_limit
        self.deadband = deadband
        self.camera_pitch_deg = camera_pitch_deg
        self.camera_hfov_deg = camera_hfov_deg
        self.target_alt_m = target_alt_m
        self.target_size_frac = target_size_frac
        self.motion_window_s = motion_window_s
        self.min_motion_frac = min_motion_frac
        self.limits = np.array([max_horizontal_m_s, max_horizontal_m_s, max_vertical_m_s])
        self.max_yawspeed_deg_s = max_yawspeed_deg_s
        self.caps = Limits(max_horizontal_m_s, max_vertical_m_s, max_yawspeed_deg_s)  # the command's caps
        self.filter = (
            IirFilter(*coefficients, channels=4) if coefficients else make_filter(filter_preset, fs_hz, 4)
        )
        self._history: deque[tuple[float, float, float]] = deque()
        self.reset()

    def reset(self) -> None:
        """Forget the target: filter state, integrators, motion history (call on target loss)."""
        self.filter.reset()
        self._history.clear()
        self._integral = np.zeros(3)
        self._prev_error: np.ndarray | None = None
        self._prev_t: float | None = None
        self.last_direction = np.zeros(4)

    def update(
        self,
        box: Box | None,
        frame_size: tuple[int, int],
        t: float,
        altitude_m: float | None = None,
        attitude_deg: tuple[float, float] | None = None,
    ) -> VelocityCommand:
        """One control step.

        Args:
            box: the target's box [x0, y0, x1, y1] in pixels, or None when the target is lost.
            frame_size: (W, H) pixels.
            t: the frame's time, seconds (monotonic clock).
            altitude_m: the vehicle's height above home, m (for altitude keeping).
            attitude_deg: (roll, pitch) of the vehicle when the frame was taken, degrees (FRD): the box
                centre is first moved to where a level camera would see it (server.flight.attitude), so
                the vehicle's own tilt does not feed back into its commands. None: no compensation.

        Returns:
            The body-frame command (zero, and the servo reset, when box is None).

        Raises:
            FlightError: box or frame size not finite / empty.
        """
        if box is None:
            self.reset()
            return ZERO_VELOCITY
        error = self._direction(box, frame_size, t, altitude_m, attitude_deg)
        error = np.where(np.abs(error) < self.deadband, 0.0, error)
        filtered = self.filter(error)
        self.last_direction = filtered
        u = self._control(filtered[:3], t)
        yaw = float(np.clip(self.yaw_k * filtered[3], -self.max_yawspeed_deg_s, self.max_yawspeed_deg_s))
        if self.target_alt_m is not None:
            forward, right, down = image_to_body(u[0], u[1], 0.0, self.camera_pitch_deg)
            down += u[2]
        else:
            forward, right, down = image_to_body(u[0], u[1], u[2], self.camera_pitch_deg)
        return self.caps.clamp(VelocityCommand(forward, right, down, yaw))

    def _direction(
        self,
        box: Box,
        frame_size: tuple[int, int],
        t: float,
        altitude_m: float | None,
        attitude_deg: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """Error vector [d_x, d_y, d_z, theta_deg] from a box (its centre levelled when attitude_deg)."""
        w, h = float(frame_size[0]), float(frame_size[1])
        x0, y0, x1, y1 = (float(v) for v in box)
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1, w, h, t)) or w <= 0 or h <= 0:
            raise FlightError(f"servo got a non-finite box {box} or frame size {frame_size}")
        cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
        if attitude_deg is not None and all(math.isfinite(a) for a in attitude_deg):
            hfov, cam_pitch = self.camera_hfov_deg, self.camera_pitch_deg
            levelled = level_pixel(cx, cy, frame_size, hfov, cam_pitch, *attitude_deg)
            cx, cy = levelled if levelled is not None else (cx, cy)
        d_x, d_y = cx / w - 0.5, -(cy / h - 0.5)
        self._history.append((t, cx, cy))
        while len(self._history) > 1 and t - self._history[0][0] > self.motion_window_s:
            self._history.popleft()
        _, ox, oy = self._history[0]
        theta = heading_deg(cx - ox, cy - oy, self.min_motion_frac * math.hypot(w, h))
        d_z = 0.0
        if self.target_alt_m is not None and altitude_m is not None and math.isfinite(altitude_m):
            d_z = altitude_m - self.target_alt_m
        elif self.target_size_frac:
            size = math.sqrt(max(x1 - x0, 0.0) * max(y1 - y0, 0.0) / (w * h))
            d_z = (self.target_size_frac - size) / self.target_size_frac
        return np.array([d_x, d_y, d_z, theta])

    def _control(self, e: np.ndarray, t: float) -> np.ndarray:
        """P or PID on the filtered error (x, y, z); returns the saturated demand, m/s."""
        u = self.kp * e
        if self.mode == "PID":
            dt = (t - self._prev_t) if self._prev_t is not None else 0.0
            if dt > 0.0:
                deriv = (e - self._prev_error) / dt if self._prev_error is not None else np.zeros(3)
                trial = self._integral + self.ki * e * dt
                unsat = u + trial
                # Anti-windup: freeze a channel's integral while its output saturates the same way.
                pushing = (np.abs(unsat) > self.limits) & (np.sign(unsat) == np.sign(e))
                self._integral = np.where(pushing, self._integral, trial)
                self._integral = np.clip(self._integral, -self.integral_limit, self.integral_limit)
                u = u + self._integral + self.kd * deriv
            else:
                u = u + self._integral
        self._prev_error, self._prev_t = e.copy(), t
        return np.clip(u, -self.limits, self.limits)
