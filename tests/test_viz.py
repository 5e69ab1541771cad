"""The viser scene: frame conversions and a real viser server."""

from __future__ import annotations

import math
import urllib.request

import numpy as np
import pytest
import viser.transforms as vtf
from hypothesis import given
from hypothesis import strategies as st

from server.viz import Scene3D, body_wxyz, camera_wxyz, ned_to_enu

angles = st.floats(-360, 360, allow_nan=False)


def test_ned_to_enu():
    np.testing.assert_allclose(ned_to_enu((1.0, 2.0, -5.0)), [2.0, 1.0, 5.0])


@given(angles)
def test_body_forward_points_along_heading(yaw_deg):
    fwd = vtf.SO3(body_wxyz(yaw_deg)).as_matrix() @ np.array([1.0, 0.0, 0.0])
    # ENU: heading 0 = north (+y), 90 = east (+x).
    expected = [math.sin(math.radians(yaw_deg)), math.cos(math.radians(yaw_deg)), 0.0]
    np.testing.assert_allclose(fwd, expected, atol=1e-9)


def test_down_looking_camera_axes():
    r = vtf.SO3(camera_wxyz(-90.0)).as_matrix()
    np.testing.assert_allclose(r[:, 2], [0, 0, -1], atol=1e-9)  # optical axis: down
    np.testing.assert_allclose(r[:, 1], [-1, 0, 0], atol=1e-9)  # image down: body backward
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-9)  # image right: body right (-y left)


@given(st.floats(-90, 0, allow_nan=False))
def test_camera_rotation_is_proper(tilt):
    r = vtf.SO3(camera_wxyz(tilt)).as_matrix()
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


class FakeClock:
    """Seconds that advance only when a test says so."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _enu_polyline(ned: list[tuple[float, float, float]] | np.ndarray) -> np.ndarray:
    """The (K-1, 2, 3) ENU line segments joining NED points in order (what a trail handle should hold)."""
    enu = np.array([[e, n, -d] for n, e, d in ned])
    return np.stack([enu[:-1], enu[1:]], axis=1)


@pytest.mark.slow
def test_scene_serves_and_updates():
    clock = FakeClock()
    scene = Scene3D(port=0, clock=clock)
    try:
        with urllib.request.urlopen(scene.url, timeout=5) as resp:
            assert resp.status == 200
            assert b"<html" in resp.read(4096).lower()
        drone = [(i * 0.5, 0.0, -5.0) for i in range(5)]
        target = [(i * 0.5 + 1.0, 0.0, 0.0) for i in range(5)]
        for i in range(5):
            clock.t = float(i)  # 1 s apart: every update is sent at the default 1 Hz
            assert scene.update(drone[i], 10.0 * i, target[i])
        # What viser shows (and sends to every client): the last pose, and both whole trails, in ENU.
        np.testing.assert_allclose(scene._drone.position, [0.0, 2.0, 5.0])
        np.testing.assert_allclose(scene._drone.wxyz, body_wxyz(40.0), atol=1e-6)
        np.testing.assert_allclose(scene._camera.wxyz, camera_wxyz(-90.0), atol=1e-6)
        np.testing.assert_allclose(scene._target.position, [0.0, 3.0, 0.0])
        assert scene._target.visible
        np.testing.assert_allclose(scene._drone_trail.points, _enu_polyline(drone))
        np.testing.assert_allclose(scene._target_trail.points, _enu_polyline(target))
        recorded = np.array([(0.0, 0.0, -1.0), (0.0, 1.0, -2.0), (0.0, 2.0, -3.0)])
        scene.replay(recorded, None)
        np.testing.assert_allclose(scene._drone_trail.points, _enu_polyline(recorded))
        assert scene._drone_trail.visible
        assert not scene._target_trail.visible  # a run without a target: the live target trail goes
    finally:
        scene.stop()


@pytest.mark.slow
def test_scene_sends_at_most_max_hz_and_only_changes():
    clock = FakeClock()
    scene = Scene3D(port=0, max_hz=2.0, clock=clock)
    try:
        sent = []
        for i in range(45):  # 3 s of a 15 Hz caller, the drone flying north at 1 m/s
            clock.t = i / 15.0
            sent.append(scene.update((clock.t, 0.0, -5.0), 0.0, (clock.t + 1.0, 0.0, 0.0)))
        assert sent[0], "the first update is shown"
        assert sum(sent) == 6, sent  # t = 0, 0.53, 1.0, 1.53, 2.0, 2.53: 2 Hz, no faster
        assert len(scene._trails["drone"]) == 45  # the trails keep every 6.7 cm step all the same
        clock.t = 3.2
        assert scene.update((3.0, 0.0, -5.0), 0.0, (4.0, 0.0, 0.0)), "where it stopped is shown"
        before = scene.sends
        rng = np.random.default_rng(0)
        for i in range(45):  # 3 s hovering with 1 cm of telemetry noise and the target parked
            clock.t = 3.3 + i / 15.0
            jitter = rng.normal(0.0, 0.01, 3)
            scene.update((3.0 + jitter[0], jitter[1], -5.0 + jitter[2]), 0.5 * jitter[0], (4.0, 0.0, 0.0))
        assert scene.sends == before, "an unchanged scene was sent again"
        clock.t = 7.0
        assert scene.update((3.0, 0.0, -5.0), 10.0, (4.0, 0.0, 0.0)), "a 10 degree turn is a change"
    finally:
        scene.stop()


def test_scene_refuses_a_zero_rate():
    with pytest.raises(ValueError, match="max_hz"):
        Scene3D(port=0, max_hz=0.0)


@pytest.mark.slow
def test_the_ground_estimate_is_drawn_beside_the_true_target():
    clock = FakeClock()
    scene = Scene3D(port=0, clock=clock)
    try:
        estimates = [(i * 0.5, 0.2, 0.0) for i in range(4)]
        for i in range(4):
            clock.t = float(i)  # 1 s apart: every update is sent at the default 1 Hz
            assert scene.update((0.0, 0.0, -5.0), 0.0, (i * 0.5, 0.0, 0.0), estimate_ned=estimates[i])
        np.testing.assert_allclose(scene._estimate.position, [0.2, 1.5, 0.0])
        np.testing.assert_allclose(scene._target.position, [0.0, 1.5, 0.0])
        assert scene._estimate.visible
        assert scene._target.visible
        np.testing.assert_allclose(scene._estimate_trail.points, _enu_polyline(estimates))
        clock.t = 4.0
        assert scene.update((0.0, 0.0, -5.0), 0.0, (2.0, 0.0, 0.0), estimate_ned=None)  # estimate lost
        assert not scene._estimate.visible
        assert scene._target.visible
        np.testing.assert_allclose(scene._target.position, [0.0, 2.0, 0.0])
    finally:
        scene.stop()
