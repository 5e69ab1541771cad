"""Ground-plane target estimates: projection round trips, agreement with the sim's camera, the filter."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from server.flight.attitude import pinhole
from server.flight.ground_target import GroundEstimate, GroundTracker, ground_point, project_ground
from sim.camera import DronePose, PinholeCamera
from sim.scenario import CameraSpec

FRAME = (640, 480)
HFOV = 70.0


def _box(x: float, y: float, half: float = 12.0) -> tuple[float, float, float, float]:
    return (x - half, y - half, x + half, y + half)


def test_ground_point_inverts_project_ground_over_attitudes() -> None:
    checked = 0
    offsets = np.linspace(-12.0, 12.0, 7)  # m, ground points around the vehicle
    poses = itertools.product((-20.0, 0.0, 20.0), (-20.0, 0.0, 20.0), (0.0, 135.0, -100.0, 270.0))
    for (roll, pitch, yaw), tilt, height in itertools.product(poses, (-90.0, -60.0, -30.0), (2.0, 7.0, 20.0)):
        drone = (3.0, -2.0, -height)
        for dn, de in itertools.product(offsets, offsets):
            p = (drone[0] + dn, drone[1] + de)
            px = project_ground(*p, FRAME, HFOV, tilt, roll, pitch, yaw, drone)
            if px is None:
                continue
            got = ground_point(*px, FRAME, HFOV, tilt, roll, pitch, yaw, drone)
            assert got is not None
            assert math.hypot(got[0] - p[0], got[1] - p[1]) < 1e-6
            checked += 1
    assert checked > 5000  # most points are in front of the camera: the loop is not vacuous


@pytest.mark.parametrize(
    ("frame", "hfov", "tilt"),
    [((640, 480), 70.0, -90.0), ((640, 480), 70.0, -60.0), ((800, 450), 90.0, -30.0)],
)
@pytest.mark.parametrize(
    "drone",
    [
        DronePose(0.0, 0.0, -5.0, yaw_deg=0.0),
        DronePose(4.0, -3.0, -8.0, yaw_deg=40.0, roll_deg=7.0, pitch_deg=-12.0),
        DronePose(-2.0, 6.0, -3.0, yaw_deg=-135.0, roll_deg=-15.0, pitch_deg=9.0),
        DronePose(1.0, 1.0, -15.0, yaw_deg=250.0, roll_deg=18.0, pitch_deg=18.0),
    ],
)
def test_ground_point_agrees_with_the_simulators_camera(
    frame: tuple[int, int], hfov: float, tilt: float, drone: DronePose
) -> None:
    # the simulator's camera tilt is the same pitch of the optical axis from the body's forward axis
    spec = CameraSpec(width=frame[0], height=frame[1], hfov_deg=hfov, tilt_deg=tilt, mount_down_m=0.0)
    cam = PinholeCamera(spec)
    pose = cam.pose(drone)
    ned = (drone.n, drone.e, drone.d)
    # ground points along the camera's view: the sim back-projects a spread of pixels to the ground
    pixels = np.array(
        [[x, y] for x in np.linspace(0, frame[0] - 1, 5) for y in np.linspace(0, frame[1] - 1, 5)]
    )
    points, ahead = cam.back_project(pose, pixels)
    points = points[ahead]
    assert len(points) >= 10
    uv, depth = cam.project(pose, points)
    for (n, e, _), (x, y), z in zip(points, uv, depth, strict=True):
        assert z > 0.0
        got = ground_point(x, y, frame, hfov, tilt, drone.roll_deg, drone.pitch_deg, drone.yaw_deg, ned)
        assert got is not None
        assert math.hypot(got[0] - n, got[1] - e) < 1e-3
        back = project_ground(n, e, frame, hfov, tilt, drone.roll_deg, drone.pitch_deg, drone.yaw_deg, ned)
        assert back is not None
        assert math.hypot(back[0] - x, back[1] - y) < 1e-6


def test_rays_that_miss_the_ground_give_none() -> None:
    level = (0.0, 0.0, 0.0)
    drone = (0.0, 0.0, -5.0)
    # forward-looking and level: the top half looks above the horizon, the centre row along it
    assert ground_point(320.0, 0.0, FRAME, HFOV, 0.0, *level, drone) is None
    assert ground_point(319.5, 239.5, FRAME, HFOV, 0.0, *level, drone) is None
    bottom = ground_point(319.5, 479.0, FRAME, HFOV, 0.0, *level, drone)
    assert bottom is not None
    assert bottom[0] > 5.0  # ahead (north, yaw 0), beyond the camera's height
    # down-looking but nose up 80 deg: the image's top edge looks up past the horizon
    assert ground_point(320.0, 0.0, FRAME, HFOV, -90.0, 0.0, 80.0, 0.0, drone) is None
    # a camera at or below the ground sees no ground below it
    assert ground_point(319.5, 239.5, FRAME, HFOV, -90.0, *level, (0.0, 0.0, 0.5)) is None
    assert ground_point(319.5, 239.5, FRAME, HFOV, -90.0, *level, drone) == pytest.approx((0.0, 0.0))
    # a ground point behind a forward-looking camera has no pixel
    assert project_ground(-3.0, 0.0, FRAME, HFOV, 0.0, *level, drone) is None
    assert project_ground(3.0, 0.0, FRAME, HFOV, 0.0, *level, drone) is not None


def test_the_measurement_noise_is_the_pixel_noise_on_the_ground() -> None:
    f = pinhole(FRAME, HFOV)[0]
    centre = _box(319.5, 239.5)
    for height in (5.0, 20.0):
        tracker = GroundTracker(pixel_sigma=3.0)
        est = tracker.update(0.0, centre, FRAME, HFOV, -90.0, 0.0, 0.0, 0.0, (0.0, 0.0, -height))
        assert est is not None
        # straight down: one pixel is height / f metres on the ground
        assert est.sigma_m == pytest.approx(3.0 * height / f, rel=1e-9)
    # obliquely, at the same height, a pixel covers more ground
    oblique = GroundTracker(pixel_sigma=3.0).update(
        0.0, centre, FRAME, HFOV, -30.0, 0.0, 0.0, 0.0, (0, 0, -5.0)
    )
    assert oblique is not None
    assert oblique.sigma_m > 2.0 * 3.0 * 5.0 / f


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_filter_converges_on_a_target_at_constant_velocity(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tracker = GroundTracker(accel_sigma_mps2=1.0, pixel_sigma=3.0)
    v = np.array([0.4, -0.3])  # m/s, 0.5 m/s
    start = np.array([-1.0, 0.8])  # m
    drone = (0.2, -0.1, -5.0)
    est = None
    for i in range(151):  # 5 s at 30 Hz
        t = i / 30.0
        roll, pitch = 4.0 * math.sin(2.1 * t), -3.0 * math.cos(1.3 * t)  # the vehicle wobbles in hover
        truth = start + v * t
        px = project_ground(*truth, FRAME, HFOV, -80.0, roll, pitch, 30.0, drone)
        assert px is not None
        x, y = np.asarray(px) + rng.normal(0.0, 3.0, 2)
        est = tracker.update(t, _box(x, y), FRAME, HFOV, -80.0, roll, pitch, 30.0, drone)
    assert est is not None
    assert est.t == pytest.approx(5.0)
    truth = start + v * 5.0
    assert math.hypot(est.north_m - truth[0], est.east_m - truth[1]) < 0.15
    assert math.hypot(est.vn_mps - v[0], est.ve_mps - v[1]) < 0.15
    assert est.sigma_m < 0.05
    assert tracker.latest is est


def _feed(tracker: GroundTracker, t0: float, t1: float, v: float = 0.5) -> GroundEstimate | None:
    """Noise-free measurements of a target moving north at v m/s, seen from 5 m down, at 30 Hz."""
    est = None
    for t in np.arange(t0, t1, 1.0 / 30.0):
        px = project_ground(v * t, 0.0, FRAME, HFOV, -90.0, 0.0, 0.0, 0.0, (0.0, 0.0, -5.0))
        assert px is not None
        est = tracker.update(float(t), _box(*px), FRAME, HFOV, -90.0, 0.0, 0.0, 0.0, (0.0, 0.0, -5.0))
    return est


def test_a_long_gap_restarts_the_filter_and_a_short_one_does_not() -> None:
    tracker = GroundTracker(max_gap_s=1.0)
    moving = _feed(tracker, 0.0, 3.0)
    assert moving is not None
    assert moving.vn_mps == pytest.approx(0.5, abs=0.05)
    # a 0.8 s gap: the filter carries on with its velocity
    short = _feed(tracker, moving.t + 0.8, moving.t + 0.81)
    assert short is not None
    assert short.vn_mps == pytest.approx(0.5, abs=0.05)
    # a 1.5 s gap: the filter restarts from the new measurement, at rest and uncertain of its velocity
    restarted = _feed(tracker, short.t + 1.5, short.t + 1.51)
    assert restarted is not None
    assert restarted.vn_mps == 0.0
    assert restarted.ve_mps == 0.0
    assert restarted.north_m == pytest.approx(0.5 * restarted.t, abs=1e-6)
    assert restarted.sigma_m > short.sigma_m


def test_no_measurement_and_old_times_leave_the_estimate_unchanged() -> None:
    args = (FRAME, HFOV, -90.0, 0.0, 0.0, 0.0, (0.0, 0.0, -5.0))
    tracker, twin = GroundTracker(), GroundTracker()
    assert tracker.update(0.0, None, *args) is None
    assert tracker.latest is None
    first = tracker.update(1.0, _box(300.0, 200.0), *args)
    twin.update(1.0, _box(300.0, 200.0), *args)
    assert first is not None
    assert tracker.update(1.5, None, *args) is first
    # a box above the horizon: the pitched-up camera's top rows see sky
    assert (
        tracker.update(1.6, _box(320.0, 10.0), FRAME, HFOV, -90.0, 0.0, 80.0, 0.0, (0.0, 0.0, -5.0)) is first
    )
    # times not after the last measurement are ignored, whatever they show
    assert tracker.update(1.0, _box(600.0, 400.0), *args) is first
    assert tracker.update(0.5, _box(600.0, 400.0), *args) is first
    assert tracker.latest is first
    # and they changed nothing: the next measurement gives what a tracker that never saw them gives
    after = tracker.update(1.1, _box(310.0, 210.0), *args)
    want = twin.update(1.1, _box(310.0, 210.0), *args)
    assert after == want
    assert after is not None
    assert after.t == 1.1
    assert set(after.as_dict()) == {"t", "n", "e", "vn", "ve", "sigma_m"}
    assert after.as_dict()["n"] == round(after.north_m, 3)
