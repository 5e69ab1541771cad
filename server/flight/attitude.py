"""Attitude compensation for a body-fixed camera: where a pixel would be if the drone were level.

A multicopter tilts to accelerate, and a camera fixed to its body tilts with it: at 1.5 m/s^2 (8.7 deg) a
down-looking 70 deg camera sees the ground shift by ~70 px at 640 px. Fed to the servo as it is, that shift
closes a loop through the vehicle's own attitude (accelerating forward pitches the nose down, the target
appears further ahead, the servo asks for more speed) and the follow surges and stalls. `level_pixel` maps an
image point to the image of a virtual camera with the same position and yaw but zero roll and pitch.

Frames: camera OpenCV (x right, y down, z along the optical axis); body FRD; pixels x right, y down with the
principal point at ((W-1)/2, (H-1)/2). The camera's optical axis is pitched `camera_pitch_deg` from the
body's forward axis (0: forward-looking; -90: down-looking, image up = forward), the convention of every
camera setting of the station and of tar-sim. Attitude: roll and pitch in degrees, aerospace Z-Y-X
(pitch > 0 nose up, roll > 0 right wing down), yaw left out.
"""

from __future__ import annotations

import math

import numpy as np


def body_from_camera(camera_pitch_deg: float) -> np.ndarray:
    """3x3 rotation of camera vectors into body FRD for a camera pitched `camera_pitch_deg` (-90 = down)."""
    a = math.radians(camera_pitch_deg + 90.0)  # the optical axis' angle from straight down
    # columns: camera x (image right) -> body right; camera y (image down) -> -(image up); optical axis
    return np.array(
        [
            [0.0, -math.cos(a), math.sin(a)],
            [1.0, 0.0, 0.0],
            [0.0, math.sin(a), math.cos(a)],
        ]
    )


def level_from_body(roll_deg: float, pitch_deg: float) -> np.ndarray:
    """3x3 rotation of body FRD vectors into the yaw-aligned level frame (Ry(pitch) @ Rx(roll))."""
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(r), -math.sin(r)], [0.0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
    return ry @ rx


def pinhole(frame_size: tuple[int, int], hfov_deg: float) -> tuple[float, float, float]:
    """(f, cx, cy) pixels: focal length from the horizontal field of view, principal point at the centre."""
    w, h = frame_size
    return (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0), (w - 1) / 2.0, (h - 1) / 2.0


def level_pixel(
    x: float,
    y: float,
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    roll_deg: float,
    pitch_deg: float,
) -> tuple[float, float] | None:
    """The pixel at which the point seen at (x, y) would appear if the vehicle were level.

    Args:
        x, y: image point, pixels.
        frame_size: (W, H) pixels.
        hfov_deg: the camera's horizontal field of view, degrees.
        camera_pitch_deg: the optical axis' pitch from the body's forward axis, degrees (-90: down).
        roll_deg, pitch_deg: the vehicle's attitude, degrees (FRD, Z-Y-X).

    Returns:
        (x', y') pixels (may lie outside the frame), or None when the point would be behind the level
        camera.
    """
    f, cx, cy = pinhole(frame_size, hfov_deg)
    ray = np.array([(x - cx) / f, (y - cy) / f, 1.0])
    r_bc = body_from_camera(camera_pitch_deg)
    level = r_bc.T @ level_from_body(roll_deg, pitch_deg) @ r_bc @ ray
    if level[2] <= 1e-6:
        return None
    return cx + f * level[0] / level[2], cy + f * level[1] / level[2]
