"""The pinhole camera and renderer: projection math, truth boxes against cv2.aruco, visibility, effects."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.pipeline.track import iou
from server.pipeline.types import Box
from sim.camera import DronePose, PinholeCamera, Renderer, clip_polygon, polygon_area
from sim.scenario import CameraSpec, Scenario, load_scenario
from sim.world import World

DETECTOR = cv2.aruco.ArucoDetector(
    cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), cv2.aruco.DetectorParameters()
)


def _renderer(name: str, **camera: object) -> Renderer:
    sc = load_scenario(name)
    if camera:
        sc = sc.model_copy(update={"camera": sc.camera.model_copy(update=camera)})
    return Renderer(World(sc, grayscale=sc.camera.grayscale), PinholeCamera(sc.camera))


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return iou(Box(*a), Box(*b))


def _detect(image: np.ndarray, tag_id: int) -> tuple[float, float, float, float] | None:
    """Box of the detected tag grown from its black square to the white border (10/8 cells)."""
    corners, ids, _ = DETECTOR.detectMarkers(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
    if ids is None or tag_id not in ids.ravel():
        return None
    c = corners[list(ids.ravel()).index(tag_id)][0].astype(np.float64)
    grown = c.mean(axis=0) + (c - c.mean(axis=0)) * 10.0 / 8.0
    return (*grown.min(axis=0), *grown.max(axis=0))


poses = st.builds(
    DronePose,
    n=st.floats(-30, 30),
    e=st.floats(-30, 30),
    d=st.floats(-60, -0.5),
    yaw_deg=st.floats(0, 360),
    roll_deg=st.floats(-15, 15),
    pitch_deg=st.floats(-15, 15),
)


@settings(max_examples=200, deadline=None)
@given(pose=poses, tilt=st.floats(-90, 0), u=st.floats(0, 639), v=st.floats(0, 479))
def test_pixel_back_projected_to_the_ground_projects_back(
    pose: DronePose, tilt: float, u: float, v: float
) -> None:
    cam = PinholeCamera(CameraSpec(tilt_deg=tilt))
    p = cam.pose(pose)
    ground, ok = cam.back_project(p, np.array([[u, v]]))
    if not ok[0]:
        return  # above the horizon
    assert ground[0, 2] == pytest.approx(0.0, abs=1e-9)
    uv, z = cam.project(p, ground)
    assert z[0] > 0
    assert uv[0] == pytest.approx([u, v], abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(pose=poses, dn=st.floats(-20, 20), de=st.floats(-20, 20), h=st.floats(0, 0.4))
def test_plane_homography_agrees_with_projection(pose: DronePose, dn: float, de: float, h: float) -> None:
    cam = PinholeCamera(CameraSpec(tilt_deg=-70.0))
    p = cam.pose(pose)
    point = np.array([[pose.n + dn, pose.e + de, -h]])
    uv, z = cam.project(p, point)
    if z[0] < 0.1:
        return
    q = cam.plane_homography(p, h) @ np.array([point[0, 0], point[0, 1], 1.0])
    assert q[:2] / q[2] == pytest.approx(uv[0], rel=1e-7, abs=1e-6)
    back, ok = cam.back_project(p, uv, h)
    assert ok[0]
    assert back[0] == pytest.approx(point[0], abs=1e-6 * (1 + abs(z[0])))


@pytest.mark.parametrize(
    ("yaw", "point", "where"),
    [
        (0.0, (3.0, 0.0), "up"),
        (0.0, (0.0, 3.0), "right"),
        (90.0, (3.0, 0.0), "left"),
        (90.0, (0.0, 3.0), "up"),
    ],
)
def test_downward_camera_puts_the_nose_at_the_top(yaw: float, point: tuple[float, float], where: str) -> None:
    cam = PinholeCamera(CameraSpec())
    uv, _ = cam.project(cam.pose(DronePose(0, 0, -10, yaw)), np.array([[*point, 0.0]]))
    du, dv = uv[0] - [319.5, 239.5]
    expected = {"up": (0.0, -1.0), "right": (1.0, 0.0), "left": (-1.0, 0.0)}[where]
    assert np.array([du, dv]) / np.hypot(du, dv) == pytest.approx(expected, abs=1e-6)
    assert np.hypot(du, dv) > 50


def test_forward_camera_has_the_horizon_through_the_centre() -> None:
    cam = PinholeCamera(CameraSpec(tilt_deg=0.0))
    a, b, c = cam.horizon_line(cam.pose(DronePose(0, 0, -5, 40)))
    assert a * 319.5 + b * 239.5 + c == pytest.approx(0.0, abs=1e-9)
    assert a * 319.5 + b * 479 + c > 0  # the bottom row looks at the ground


def test_clip_polygon_and_area() -> None:
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    half = clip_polygon(square, np.array([0.0, 1.0, -5.0]))  # keep y >= 5
    assert polygon_area(half) == pytest.approx(50.0)
    assert len(clip_polygon(square, np.array([0.0, 1.0, -20.0]))) == 0


@pytest.mark.parametrize(
    ("pose", "camera"),
    [
        (DronePose(0.0, 0.0, -5.0, 0.0), {}),
        (DronePose(-0.8, 1.1, -8.0, 37.0, 3.0, -4.0), {}),
        (DronePose(-3.0, 0.5, -4.0, 10.0), {"tilt_deg": -55.0}),
        (DronePose(0.5, -0.5, -6.0, 200.0), {"grayscale": False, "noise_std": 6.0}),
    ],
)
def test_rendered_apriltag_is_detected_where_the_truth_box_says(pose: DronePose, camera: dict) -> None:
    renderer = _renderer("apriltag_sine", **camera)
    image, view = renderer.render(pose, 0.0)
    assert image.shape == (480, 640, 3)
    assert image.dtype == np.uint8
    assert view.visible
    assert view.target_box is not None
    found = _detect(image, renderer.world.scenario.target.tag_id)
    assert found is not None
    assert _iou(found, view.target_box) > 0.85


@pytest.mark.parametrize("name", ["apriltag_obstruction", "turtle_obstruction"])
def test_target_is_not_visible_while_the_occluder_covers_it(name: str) -> None:
    renderer = _renderer(name)
    occ = renderer.world.scenario.occluders[0]
    tn, te, _ = renderer.world.target_pose(occ.start_s + occ.sweep_s / 2.0)
    pose = DronePose(tn - 0.5, te + 0.3, -5.0, 15.0)
    image_mid, mid = renderer.render(pose, occ.start_s + occ.sweep_s / 2.0)
    assert not mid.visible
    assert mid.visible_fraction < 0.5
    assert mid.target_box is not None  # still where it is, just covered
    tn, te, _ = renderer.world.target_pose(occ.start_s - 0.5)
    image_before, before = renderer.render(DronePose(tn - 0.5, te + 0.3, -5.0, 15.0), occ.start_s - 0.5)
    assert before.visible
    assert before.visible_fraction > 0.95
    if name.startswith("apriltag"):
        assert _detect(image_before, 0) is not None
        assert _detect(image_mid, 0) is None


def test_partly_out_of_view_target_is_clipped_and_counted() -> None:
    renderer = _renderer("apriltag_sine", noise_std=0.0)
    cam = renderer.camera
    # Put the image's left edge through the target's centre: half of it is outside.
    pose = DronePose(0.0, 0.0, -5.0, 0.0)
    ground, _ = cam.back_project(cam.pose(pose), np.array([[0.0, 239.5]]))
    view = renderer.observe(DronePose(0.0, -ground[0, 1], -5.0, 0.0), 0.0)
    assert view.target_box is not None
    assert view.target_box[0] == 0.0
    assert view.visible_fraction == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize(
    ("pose", "camera"),
    [(DronePose(30.0, 0.0, -5.0, 0.0), {}), (DronePose(-10.0, 0.0, -5.0, 180.0), {"tilt_deg": 0.0})],
)
def test_out_of_view_target_has_no_box_and_is_not_visible(pose: DronePose, camera: dict) -> None:
    view = _renderer("apriltag_sine", **camera).observe(pose, 0.0)
    assert view.target_box is None
    assert not view.visible
    assert view.visible_fraction == 0.0


def test_grayscale_renders_equal_channels_and_colour_does_not() -> None:
    pose = DronePose(0.0, 0.0, -5.0, 0.0)
    grey, _ = _renderer("turtle_sine").render(pose, 0.0)
    assert np.array_equal(grey[..., 0], grey[..., 1])
    assert np.array_equal(grey[..., 1], grey[..., 2])
    colour, _ = _renderer("turtle_sine", grayscale=False).render(pose, 0.0)
    assert np.abs(colour[..., 0].astype(int) - colour[..., 1]).mean() > 5


def test_noise_has_the_configured_strength() -> None:
    pose = DronePose(0.0, 0.0, -5.0, 0.0)
    clean = _renderer("apriltag_sine", noise_std=0.0)
    a, _ = clean.render(pose, 0.0)
    assert np.array_equal(a, clean.render(pose, 0.0)[0])
    noisy, _ = _renderer("apriltag_sine", noise_std=4.0).render(pose, 0.0)
    diff = noisy.astype(float) - a
    assert diff.std() == pytest.approx(4.0, rel=0.15)


def _sharpness(image: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var())


def test_motion_blur_smears_only_when_the_view_moves() -> None:
    renderer = _renderer("circle", noise_std=0.0, exposure_s=0.03)
    still = DronePose(0.0, 0.0, -5.0, 0.0)
    renderer.render(still, 0.0)
    sharp, _ = renderer.render(still, 1 / 30)
    renderer.reset()
    renderer.render(DronePose(0.0, 0.0, -5.0, 0.0), 0.0)
    blurred, _ = renderer.render(DronePose(0.0, 0.4, -5.0, 0.0), 1 / 30)  # 12 m/s sideways
    assert _sharpness(blurred) < 0.7 * _sharpness(sharp)


def test_ground_uses_coarser_texture_levels_from_higher_up() -> None:
    renderer = _renderer("apriltag_sine", noise_std=0.0)
    cam, ground = renderer.camera, renderer.world.ground
    levels = []
    for alt in (2.0, 20.0, 200.0):
        pose = cam.pose(DronePose(0.0, 0.0, -alt, 0.0))
        H = cam.plane_homography(pose)
        rect = np.array([[0, 0], [639, 0], [639, 479], [0, 479]], float)
        levels.append(renderer._ground_level(pose, H, rect, (1.0, 1.0)))
    assert levels[0] < levels[1] < levels[2] <= len(ground.levels) - 1
    image, _ = renderer.render(DronePose(0.0, 0.0, -200.0, 0.0), 0.0)
    outside = np.array(renderer.world.outside_value[:1])
    assert (image[0, 0, 0] == outside).all()  # beyond the 100 m extent: the plain surround


def test_oblique_view_shows_sky_above_the_horizon() -> None:
    renderer = _renderer("stop_and_go", tilt_deg=-10.0, noise_std=0.0)
    image, _ = renderer.render(DronePose(0.0, 0.0, -3.0, 0.0), 0.0)
    assert np.all(image[0] == renderer.world.sky_value[0])
    assert image[-1].std() > 3  # textured ground at the bottom


def test_renderer_is_deterministic_for_a_seed() -> None:
    sc = Scenario()
    a = Renderer(World(sc), PinholeCamera(sc.camera), seed=3).render(DronePose(0, 0, -5, 0), 1.0)[0]
    b = Renderer(World(sc), PinholeCamera(sc.camera), seed=3).render(DronePose(0, 0, -5, 0), 1.0)[0]
    assert np.array_equal(a, b)
