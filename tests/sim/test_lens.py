"""The lens (sim/lens.py): radial distortion of the sensor camera's image, and the truth boxes through it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim.camera import DronePose, PinholeCamera, projected_box
from sim.lens import Lens
from sim.scenario import load_scenario
from sim.sensor import SensorCamera
from sim.world import World
from tests.sim.test_sensor import QUIET, _scenario, _sensor

K1 = -0.08  # a wide-angle lens's mild barrel distortion (SensorSpec.distortion_k1)


@pytest.fixture(scope="module")
def camera() -> PinholeCamera:
    return PinholeCamera(load_scenario("turtle_sine").camera)


def test_distortion_and_its_inverse_agree_and_barrel_pulls_the_corners_in(camera: PinholeCamera) -> None:
    lens = Lens(camera, K1)
    ys, xs = np.mgrid[0 : camera.height : 37, 0 : camera.width : 41].astype(np.float64)
    px = np.stack([xs.ravel(), ys.ravel()], axis=1)
    np.testing.assert_allclose(lens.distort(lens.undistort(px)), px, atol=0.01)
    c = camera.K[:2, 2]
    np.testing.assert_allclose(lens.distort(c[None, :]), c[None, :])  # the centre stays
    corner = np.array([[0.0, 0.0]])
    assert np.linalg.norm(lens.distort(corner) - c) < np.linalg.norm(corner - c) - 10.0  # > 10 px inwards
    # the frame's corners show rays from beyond the pinhole frame: the canvas reaches that far
    assert np.all(lens.undistort(corner) < 0.0)
    assert lens.margin_px >= -float(lens.undistort(corner).min())
    assert lens.canvas.K[0, 0] == pytest.approx(camera.K[0, 0])


def test_the_image_bends_at_the_edges_and_keeps_its_centre() -> None:
    sc = _scenario("turtle_sine")
    pose = DronePose(0.3, -0.2, -5.0, 10.0)
    flat = _sensor(sc, **QUIET).render(pose, 1.0)[0][..., 0].astype(np.float64)
    bent = _sensor(sc, **{**QUIET, "distortion_k1": K1}).render(pose, 1.0)[0][..., 0].astype(np.float64)
    h, w = flat.shape
    centre = np.abs(flat - bent)[h // 2 - 20 : h // 2 + 20, w // 2 - 20 : w // 2 + 20].mean()
    corner = np.abs(flat - bent)[:60, :60].mean()
    assert centre < 3.0  # interpolation only
    assert corner > 4.0 * max(centre, 1.0)


def test_the_truth_box_is_where_the_distorted_image_shows_the_target(camera: PinholeCamera) -> None:
    """A target near the frame's corner: the remapped image of its pinhole footprint and the truth box the
    sensor camera reports for it agree, and both differ from the pinhole box."""
    sc = _scenario("turtle_sine")
    cam = SensorCamera(World(sc, grayscale=True), camera, sc.camera.sensor.model_copy(update=QUIET | {
        "distortion_k1": K1}), sc.lighting)  # fmt: skip
    lens = cam.lens
    assert lens is not None
    t = 1.0
    tn, te, _ = cam.world.target_pose(t)
    drone = DronePose(tn + 2.2, te + 3.0, -5.0, 0.0)  # the target towards a corner of the view
    pose = camera.pose(drone)
    uv, _ = camera.project(pose, cam.world.target_quad(t).corners_ned)
    pinhole = projected_box(uv, camera.width, camera.height)
    view = cam.observe(drone, t)
    assert pinhole is not None
    assert view.target_box is not None
    m = lens.margin_px
    footprint = np.zeros((lens.canvas.height, lens.canvas.width), np.uint8)
    cv2.fillConvexPoly(footprint, np.round((uv + m) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    ys, xs = np.nonzero(lens.apply(footprint) > 127)
    seen = (xs.min(), ys.min(), xs.max(), ys.max())
    np.testing.assert_allclose(view.target_box, seen, atol=1.5)
    assert max(abs(a - b) for a, b in zip(view.target_box, pinhole, strict=True)) > 3.0


def test_no_distortion_means_no_lens(camera: PinholeCamera) -> None:
    sc = _scenario("turtle_sine")
    assert _sensor(sc, distortion_k1=0.0, distortion_k2=0.0).lens is None
    assert _sensor(sc).lens is None  # off by default (docs/benchmarks.md says why)
    assert _sensor(sc, distortion_k1=K1).lens is not None
