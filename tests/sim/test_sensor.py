"""The sensor camera (sim/sensor.py, sim/optics.py, sim/lighting.py): each effect changes the image by the
amount its model says, is seeded and repeatable, and the clean camera keeps the plain render."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest

from sim.camera import DronePose, PinholeCamera, Renderer
from sim.cli import make_camera
from sim.lighting import Lighting
from sim.scenario import LightingSpec, Scenario, SensorSpec, ShadeSpec, load_scenario
from sim.sensor import AutoExposure, SensorCamera
from sim.world import World

# Every effect off: what remains is the exposure scaling of the plain render.
QUIET = {
    "full_well_e": 1e6, "read_noise_e": 0.0, "vignetting": 0.0, "readout_s": 0.0, "motion_blur": False,
    "distortion_k1": 0.0,
}  # fmt: skip


def _scenario(name: str = "apriltag_sine", **camera: object) -> Scenario:
    sc = load_scenario(name)
    return sc.model_copy(update={"camera": sc.camera.model_copy(update=camera)})


def _sensor(
    sc: Scenario, seed: int = 0, lighting: LightingSpec | None = None, **sensor: object
) -> SensorCamera:
    spec = sc.camera.sensor.model_copy(update={"ae_tau_s": 0.0, **sensor})
    world = World(sc, grayscale=sc.camera.grayscale)
    return SensorCamera(world, PinholeCamera(sc.camera), spec, lighting or sc.lighting, seed=seed)


def _grey(img: np.ndarray) -> np.ndarray:
    return img[..., 0].astype(np.float64)


def _sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(img[..., 0], cv2.CV_64F).var())


POSE = DronePose(0.0, 0.0, -5.0, 0.0)
GRASS = DronePose(20.0, 20.0, -5.0, 0.0)  # nothing in view but the ground


def test_clean_camera_is_the_plain_render() -> None:
    sc = load_scenario("turtle_sine")
    world = World(sc, grayscale=True)
    clean = make_camera(sc, world, camera="clean")
    plain = Renderer(world, PinholeCamera(sc.camera))
    for i in range(3):
        a, va = clean.render(POSE, i / 30)
        b, vb = plain.render(POSE, i / 30)
        np.testing.assert_array_equal(a, b)
        assert va == vb
    assert isinstance(make_camera(sc, world), SensorCamera)


def test_sensor_frames_repeat_for_a_seed_and_differ_across_seeds() -> None:
    sc = load_scenario("turtle_sine")
    poses = [DronePose(0.1 * i, 0.05 * i, -5.0, 3.0 * i, 1.0, -2.0) for i in range(4)]
    runs = []
    for seed in (0, 0, 1):
        cam = _sensor(sc, seed)
        runs.append([cam.render(p, i / 30)[0] for i, p in enumerate(poses)])
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(np.any(a != c) for a, c in zip(runs[0], runs[2], strict=True))


def test_noise_has_the_strength_of_shot_and_read_noise() -> None:
    sc = _scenario(noise_std=0.0)
    quiet = _sensor(sc, **QUIET).render(POSE, 0.0)[0]
    spec = {**QUIET, "full_well_e": 4000.0, "read_noise_e": 4.0}
    noisy = _sensor(sc, **spec).render(POSE, 0.0)[0]
    signal, diff = _grey(quiet), _grey(noisy) - _grey(quiet)
    mid = (signal > 60) & (signal < 200)  # away from clipping at 0 and 255
    c = 255.0 / 4000.0  # gain 1 in full sun (the AE's level stays under the reference exposure)
    predicted = np.sqrt(c * signal[mid] + (c * 4.0) ** 2)
    measured = diff[mid].std()
    # 1 grey level of rounding noise (sqrt(1/12)) on top; the model's std must hold within 15 %
    assert measured == pytest.approx(float(np.sqrt(np.mean(predicted**2) + 1 / 12)), rel=0.15)


def test_vignetting_darkens_the_corners_by_its_share() -> None:
    sc = _scenario(noise_std=0.0)
    flat = _grey(_sensor(sc, **QUIET).render(GRASS, 0.0)[0])
    vig = _grey(_sensor(sc, **{**QUIET, "vignetting": 0.3}).render(GRASS, 0.0)[0])
    ratio = vig / np.maximum(flat, 1.0)
    centre = np.median(ratio[220:260, 300:340])
    corner = np.median(ratio[:12, :12])
    assert corner / centre == pytest.approx(0.7, abs=0.05)


def test_auto_exposure_lags_a_brightness_step_with_its_time_constant() -> None:
    spec = SensorSpec(ae_tau_s=0.4)
    ae = AutoExposure(spec)
    level0 = ae.update(0.36, 0.0)
    level = lambda e: e.time_s / spec.exposure_ref_s * e.gain  # noqa: E731
    assert level(level0) == pytest.approx(1.0)
    steps = [ae.update(0.144, 1 / 30) for _ in range(12)]  # the scene x0.4 for 0.4 s
    logs = [math.log(level(e)) for e in steps]
    assert all(b > a for a, b in itertools.pairwise(logs))
    # after one time constant the log level has covered 1 - 1/e of the way to log(1 / 0.4)
    assert logs[-1] / math.log(2.5) == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)
    assert steps[-1].time_s <= spec.exposure_max_s
    assert steps[-1].gain >= 1.0


def test_a_shade_falling_over_the_view_darkens_frames_until_the_exposure_catches_up() -> None:
    sc = _scenario(noise_std=0.0)
    cam = _sensor(sc, **{**QUIET, "ae_tau_s": 0.4})
    sunny = [_grey(cam.render(POSE, i / 30)[0]).mean() for i in range(3)]
    everywhere = ShadeSpec(center=(-100.0, 0.0), direction_deg=0.0, speed_m_s=0.0, brightness=0.4)
    cam.lighting = Lighting(LightingSpec(shade=everywhere))
    shaded = [_grey(cam.render(POSE, (3 + i) / 30)[0]).mean() for i in range(60)]
    # the first shaded frame: x0.4, with one 1/30 s step of the exposure's lag towards x2.5
    assert shaded[0] / sunny[-1] == pytest.approx(0.4 * 2.5 ** (1.0 - math.exp(-1.0 / 12.0)), rel=0.08)
    assert shaded[-1] / sunny[-1] == pytest.approx(1.0, abs=0.1)  # 2 s = 5 time constants later
    assert cam.exposure.time_s > sc.camera.sensor.exposure_ref_s  # a longer exposure, not only gain


def test_vehicle_motion_blurs_the_frame_and_a_still_vehicle_does_not() -> None:
    sc = _scenario(noise_std=0.0)
    cams = [_sensor(sc, **{**QUIET, "motion_blur": b}) for b in (True, False, True, False)]
    for cam in cams:
        cam.render(POSE, 0.0)
    fast = DronePose(0.0, 0.1, -5.0, 0.0)  # 3 m/s east: ~14 px per frame, ~2 px in a 4-6 ms exposure
    img_moving, img_sharp = cams[0].render(fast, 1 / 30)[0], cams[1].render(fast, 1 / 30)[0]
    assert _sharpness(img_moving) < 0.8 * _sharpness(img_sharp)
    np.testing.assert_array_equal(cams[2].render(POSE, 1 / 30)[0], cams[3].render(POSE, 1 / 30)[0])
    gx = np.abs(np.diff(_grey(img_moving), axis=1)).mean() / np.abs(np.diff(_grey(img_sharp), axis=1)).mean()
    gy = np.abs(np.diff(_grey(img_moving), axis=0)).mean() / np.abs(np.diff(_grey(img_sharp), axis=0)).mean()
    assert gx < gy  # smeared along x (east is image right for a north-facing downward camera)


def test_a_moving_target_is_blurred_over_its_footprint_only() -> None:
    sc = _scenario("turtle_fast", noise_std=0.0)
    pose = DronePose(*sc.target.motion.points[0], -5.0, 0.0)
    long = {**QUIET, "exposure_ref_s": 0.02, "exposure_max_s": 0.02}  # 1.5 m/s: ~2.7 px in 20 ms
    blur, sharp = _sensor(sc, **{**long, "motion_blur": True}), _sensor(sc, **long)
    t0 = 2.0  # cruising at 1.5 m/s along the first leg
    for cam in (blur, sharp):
        cam.render(pose, t0 - 1 / 30)
    a, view = blur.render(pose, t0)
    b, _ = sharp.render(pose, t0)
    x0, y0, x1, y1 = (int(v) for v in view.target_box)
    inside = np.abs(_grey(a)[y0:y1, x0:x1] - _grey(b)[y0:y1, x0:x1]).mean()
    far = np.abs(_grey(a)[:60, :60] - _grey(b)[:60, :60]).mean()
    assert inside > 1.0
    assert far == 0.0


def test_rolling_shutter_skews_rows_by_the_readout_delay() -> None:
    sc = _scenario(noise_std=0.0)
    rs, gs = _sensor(sc, **{**QUIET, "readout_s": 0.03}), _sensor(sc, **QUIET)
    for cam in (rs, gs):
        cam.render(DronePose(0.0, 0.0, -5.0, 0.0), 0.0)
    pose = DronePose(0.0, 0.1, -5.0, 0.0)  # 3 m/s east
    a, b = _grey(rs.render(pose, 1 / 30)[0]), _grey(gs.render(pose, 1 / 30)[0])
    f = PinholeCamera(sc.camera).K[0, 0]
    px_s = 3.0 * f / 5.1  # image speed of the ground (camera 5.1 m above it), px/s
    shifts = []
    for rows in (slice(20, 100), slice(380, 460)):
        (dx, _), _ = cv2.phaseCorrelate(b[rows].astype(np.float32), a[rows].astype(np.float32))
        shifts.append(dx)
    expected = px_s * 0.03 * (400 - 0) / 479  # the two strips' centres are 400 rows apart
    assert abs(shifts[1] - shifts[0]) == pytest.approx(expected, rel=0.2)


def test_lighting_stays_within_its_range_and_moves() -> None:
    sc = load_scenario("apriltag_shadows")
    light = Lighting(sc.lighting)
    grid = np.stack(np.meshgrid(np.linspace(-10, 10, 41), np.linspace(-10, 10, 41)), axis=-1).reshape(-1, 2)
    values = np.concatenate([light.at(grid, t) for t in np.arange(0.0, 40.0, 2.0)])
    assert values.min() == pytest.approx(0.4, abs=0.01)
    assert values.max() == pytest.approx(1.0, abs=0.01)
    assert np.any(light.at(grid, 0.0) != light.at(grid, 5.0))
    np.testing.assert_array_equal(Lighting(sc.lighting).at(grid, 3.0), light.at(grid, 3.0))
    assert np.any(Lighting(sc.lighting, seed=1).at(grid, 3.0) != light.at(grid, 3.0))


def test_shadows_darken_the_shaded_part_of_the_frame() -> None:
    sc = _scenario(noise_std=0.0)
    shade = LightingSpec(shade=ShadeSpec(center=(0.0, 0.0), speed_m_s=0.0, travel_m=0.0, brightness=0.45))
    lit, unlit = _sensor(sc, lighting=shade, **QUIET), _sensor(sc, **QUIET)
    a, b = _grey(lit.render(POSE, 0.0)[0]), _grey(unlit.render(POSE, 0.0)[0])
    ratio = a / np.maximum(b, 1.0)  # the shade lies east of the edge at e = 0: the right half
    assert np.median(ratio[:, 400:]) / np.median(ratio[:, :240]) == pytest.approx(0.45, abs=0.04)
