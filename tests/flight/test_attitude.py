"""Attitude compensation against the simulator's own camera model (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pytest

from server.flight.attitude import level_pixel
from sim.camera import DronePose, PinholeCamera
from sim.scenario import CameraSpec


@pytest.mark.parametrize("cam_pitch", [-90.0, -60.0])
@pytest.mark.parametrize(("roll", "pitch"), [(0.0, -9.0), (6.0, 0.0), (-5.0, 7.0)])
def test_a_tilted_view_maps_onto_the_level_view(cam_pitch: float, roll: float, pitch: float) -> None:
    cam = PinholeCamera(CameraSpec(hfov_deg=70.0, tilt_deg=cam_pitch, mount_down_m=0.0))
    ground = np.array([[1.0, 0.5, 0.0], [2.5, -1.5, 0.0], [-0.5, 1.0, 0.0]])  # NED, m
    tilted = cam.project(
        cam.pose(DronePose(0.0, 0.0, -5.0, yaw_deg=30.0, roll_deg=roll, pitch_deg=pitch)), ground
    )[0]
    level = cam.project(cam.pose(DronePose(0.0, 0.0, -5.0, yaw_deg=30.0)), ground)[0]
    for (x, y), want in zip(tilted, level, strict=True):
        got = level_pixel(x, y, (640, 480), 70.0, cam_pitch, roll, pitch)
        assert got is not None
        assert np.hypot(got[0] - want[0], got[1] - want[1]) < 0.05  # px
    # and the tilt matters: uncompensated, the same points are tens of pixels off
    assert np.max(np.hypot(*(tilted - level).T)) > 20.0


def test_level_is_the_identity_and_behind_is_none() -> None:
    assert level_pixel(100.0, 50.0, (640, 480), 70.0, -90.0, 0.0, 0.0) == pytest.approx((100.0, 50.0))
    # nose down 80 deg: the bottom rows look back above the horizon, where a level camera cannot see
    assert level_pixel(320.0, 479.0, (640, 480), 70.0, -90.0, 0.0, -80.0) is None
