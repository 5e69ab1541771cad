"""Keep the target in view of a body-fixed camera: caps on how hard the vehicle may accelerate.

A multicopter tilts to accelerate (tilt = atan(a / g)), and a camera fixed to its body turns with it, so the
whole image shifts: accelerating towards a target pushes it *further out* of the picture (towards it at
forward acceleration the nose goes down and a down-looking camera looks back). A target re-found near the
edge of the image is then lost again by the very manoeuvre meant to catch it (tar-gcs eval,
apriltag_obstruction: re-acquired 175 px below the centre, out of the 480 px frame 0.2 s later).

`view_accel_bounds` finds, for each horizontal body direction, the largest acceleration whose tilt keeps the
target's box inside the frame (with a pad), starting from the vehicle's current attitude: the current tilt is
already in the image. The offboard session's rate-of-change limit applies them (`Limits.ramp`), so a target
near the edge is followed gently and one near the centre at the full acceleration limit. Zero commands of
STOP and the watchdog skip the ramp, as before: stopping is never slowed down.

Frames and conventions as in server.flight.attitude: pixels x right, y down; body FRD; roll > 0 right wing
down, pitch > 0 nose up; accelerating forward pitches the nose down by atan(a / g).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.flight.attitude import body_from_camera, level_from_body, pinhole

GRAVITY_M_S2 = 9.80665
MAX_TILT_DEG = 35.0  # PX4's MPC_TILTMAX_AIR: no acceleration needs more
_STEPS = np.linspace(0.0, 1.0, 71)  # candidate tilts, as a fraction of MAX_TILT_DEG (0.5 deg apart)


@dataclass(frozen=True)
class ViewBounds:
    """Caps on the horizontal acceleration in each body direction, m/s^2 (all > 0)."""

    forward_m_s2: float
    backward_m_s2: float
    right_m_s2: float
    left_m_s2: float


def view_accel_bounds(
    box: tuple[float, float, float, float],
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    attitude_deg: tuple[float, float],
    *,
    pad_frac: float = 0.1,
    floor_m_s2: float = 0.3,
) -> ViewBounds:
    """The accelerations (one per body direction) that keep `box` inside the frame.

    Args:
        box: the target's box XYXY, pixels, as seen at attitude_deg.
        frame_size: (W, H) pixels.
        hfov_deg: the camera's horizontal field of view, degrees.
        camera_pitch_deg: the optical axis' pitch from the body's forward axis, degrees (-90: down).
        attitude_deg: (roll, pitch) of the vehicle when the frame was taken, degrees.
        pad_frac: margin kept between the box and the frame's border, as a fraction of the box's size.
        floor_m_s2: the smallest cap returned: a target already at the edge is still followed, slowly.

    Returns:
        ViewBounds; a direction that keeps the box inside up to MAX_TILT_DEG gets g * tan(MAX_TILT_DEG).
    """
    w, h = frame_size
    x0, y0, x1, y1 = box
    pad_x, pad_y = pad_frac * max(x1 - x0, 0.0), pad_frac * max(y1 - y0, 0.0)
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], dtype=np.float64)
    roll, pitch = attitude_deg
    rays = _level_rays(corners, frame_size, hfov_deg, camera_pitch_deg, roll, pitch)
    limits = (pad_x, pad_y, w - pad_x, h - pad_y)
    # (sign of the change, which angle): nose down to go forward, right wing down to go right
    tilts = [
        _largest_tilt(rays, frame_size, hfov_deg, camera_pitch_deg, limits, roll, pitch, axis, sign)
        for axis, sign in (("pitch", -1.0), ("pitch", 1.0), ("roll", 1.0), ("roll", -1.0))
    ]
    caps = [max(floor_m_s2, GRAVITY_M_S2 * math.tan(math.radians(t))) for t in tilts]
    return ViewBounds(*caps)


def _level_rays(
    px: np.ndarray,
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    roll: float,
    pitch: float,
) -> np.ndarray:
    """(N, 3) rays of pixels `px` (N, 2) in the yaw-aligned level frame."""
    f, cx, cy = pinhole(frame_size, hfov_deg)
    cam = np.column_stack([(px[:, 0] - cx) / f, (px[:, 1] - cy) / f, np.ones(len(px))])
    return (level_from_body(roll, pitch) @ body_from_camera(camera_pitch_deg) @ cam.T).T


def _rotations(axis: str, angles_deg: np.ndarray, other_deg: float) -> np.ndarray:
    """(K, 3, 3) level_from_body for K angles of one axis, the other axis held (Ry(pitch) @ Rx(roll))."""
    a = np.radians(angles_deg)
    c, s = np.cos(a), np.sin(a)
    o = math.radians(other_deg)
    co, so = math.cos(o), math.sin(o)
    if axis == "pitch":  # a = pitch, o = roll
        return np.stack(
            [
                np.stack([c, s * so, s * co], axis=-1),
                np.broadcast_to([0.0, co, -so], (len(a), 3)),
                np.stack([-s, c * so, c * co], axis=-1),
            ],
            axis=1,
        )
    return np.stack(  # a = roll, o = pitch
        [
            np.stack([np.full_like(a, co), so * s, so * c], axis=-1),
            np.stack([np.zeros_like(a), c, -s], axis=-1),
            np.stack([np.full_like(a, -so), co * s, co * c], axis=-1),
        ],
        axis=1,
    )


def _largest_tilt(
    rays: np.ndarray,
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    limits: tuple[float, float, float, float],
    roll: float,
    pitch: float,
    axis: str,
    sign: float,
) -> float:
    """The largest tilt (deg, >= 0, from level) in one direction at which every ray projects inside limits.

    Tilts from level up to the current one count as reachable whatever they show (the vehicle is there
    already); above it, the search stops at the first tilt that would push a corner out.
    """
    f, cx, cy = pinhole(frame_size, hfov_deg)
    current = max(0.0, sign * (pitch if axis == "pitch" else roll))
    tilts = _STEPS * MAX_TILT_DEG
    rot = _rotations(axis, sign * tilts, roll if axis == "pitch" else pitch)  # (K, 3, 3)
    cam = np.einsum("ij,kjl,nl->kni", body_from_camera(camera_pitch_deg).T, rot.transpose(0, 2, 1), rays)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = cx + f * cam[..., 0] / z, cy + f * cam[..., 1] / z
    inside = (z > 1e-6) & (u >= limits[0]) & (v >= limits[1]) & (u <= limits[2]) & (v <= limits[3])
    ok = inside.all(axis=1) | (tilts <= current)
    bad = np.flatnonzero(~ok)
    last = (bad[0] - 1) if len(bad) else len(tilts) - 1
    return float(tilts[last]) if last >= 0 else 0.0
