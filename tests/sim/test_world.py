"""The simulated world: motions, textures, quads, occluder schedules and scenario loading."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.motion import MotionSpec, distance_at, pose_at
from sim.scenario import ScenarioError, load_scenario, parse_scenario, scenario_names
from sim.world import World, apriltag_image, ground_tile, make_texture, occluder_corners, photo_image

REQUIRED = {"apriltag_sine", "turtle_sine", "apriltag_obstruction", "turtle_obstruction", "distractors"}
KINDS = ["static", "line", "sine", "circle", "figure8", "stop_and_go"]


def _speeds(spec: MotionSpec, t0: float = 0.0, t1: float = 40.0, dt: float = 0.01) -> np.ndarray:
    pts = np.array([pose_at(spec, t)[:2] for t in np.arange(t0, t1, dt)])
    return np.hypot(*np.diff(pts, axis=0).T) / dt


@pytest.mark.parametrize("kind", KINDS)
def test_motions_are_pure_continuous_and_start_at_their_centre_or_rim(kind: str) -> None:
    spec = MotionSpec(kind=kind, center=(3.0, -2.0), speed_m_s=0.8, radius_m=2.0, heading_deg=30.0)
    assert pose_at(spec, 12.3) == pose_at(spec, 12.3)
    speeds = _speeds(spec)
    assert speeds.max() < 0.8 * 3.0  # no jumps (sine/figure8 exceed the axis speed, but boundedly)
    n, e, _ = pose_at(spec, 0.0)
    expected = math.hypot(n - 3.0, e + 2.0)
    assert expected == pytest.approx(2.0 if kind == "circle" else 0.0, abs=1e-9)


@pytest.mark.parametrize(("kind", "mean_speed"), [("line", 0.8), ("circle", 0.8), ("figure8", 0.8)])
def test_motion_speed_matches_the_spec(kind: str, mean_speed: float) -> None:
    spec = MotionSpec(kind=kind, speed_m_s=mean_speed, length_m=6.0, amplitude_m=3.0, radius_m=3.0)
    period = {"line": 15.0, "circle": 2 * math.pi * 3.0 / mean_speed, "figure8": 60.0}[kind]
    assert _speeds(spec, 0.0, period, 0.005).mean() == pytest.approx(mean_speed, rel=0.03)


def test_sine_stays_within_its_amplitude_and_length() -> None:
    spec = MotionSpec(kind="sine", speed_m_s=1.0, length_m=10.0, amplitude_m=1.5, wavelength_m=5.0)
    pts = np.array([pose_at(spec, t)[:2] for t in np.arange(0, 30, 0.05)])
    assert np.abs(pts[:, 0]).max() == pytest.approx(5.0, abs=0.06)
    assert np.abs(pts[:, 1]).max() == pytest.approx(1.5, abs=0.02)


def test_stop_and_go_stands_still_then_moves() -> None:
    spec = MotionSpec(kind="stop_and_go", speed_m_s=1.0, go_s=2.0, stop_s=3.0, length_m=100.0)
    assert distance_at(spec, 2.0) == pytest.approx(2.0)
    assert distance_at(spec, 4.9) == pytest.approx(2.0)
    assert distance_at(spec, 6.0) == pytest.approx(3.0)
    assert pose_at(spec, 3.0)[2] == pytest.approx(pose_at(spec, 1.0)[2])  # keeps its heading standing


def test_circle_heading_is_tangent() -> None:
    spec = MotionSpec(kind="circle", radius_m=2.0, speed_m_s=1.0, heading_deg=0.0)
    n, e, heading = pose_at(spec, 0.0)
    assert (n, e) == pytest.approx((2.0, 0.0))
    assert heading == pytest.approx(270.0)  # counter-clockwise from north: heading west


def test_apriltag_texture_decodes_with_its_id_and_has_a_white_border() -> None:
    img = apriltag_image(17, cell_px=10)
    assert img.shape == (100, 100)
    assert img[:10].min() == 255
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), cv2.aruco.DetectorParameters()
    )
    _, ids, _ = detector.detectMarkers(
        cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    )
    assert ids is not None
    assert ids.ravel().tolist() == [17]


def test_photo_is_cut_to_its_object_and_recolouring_changes_hue_only() -> None:
    rgb, alpha = photo_image("coffee")
    assert rgb.shape[:2] == alpha.shape
    assert alpha[alpha.shape[0] // 2, alpha.shape[1] // 2] == 255
    assert alpha[0, 0] == 0  # background outside the cut
    shifted, _ = photo_image("coffee", hue_shift_deg=90.0)
    hue = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 0].astype(int)
    hue2 = cv2.cvtColor(shifted, cv2.COLOR_RGB2HSV)[..., 0].astype(int)
    inside = alpha == 255
    assert np.median((hue2 - hue)[inside] % 180) == pytest.approx(45, abs=2)
    assert (
        abs(cv2.cvtColor(shifted, cv2.COLOR_RGB2GRAY).mean() - cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).mean())
        < 25
    )


def test_ground_tile_is_seamless_when_repeated() -> None:
    tile = ground_tile("grass").astype(int)
    assert np.abs(tile[0] - tile[-1]).mean() < 1.0
    assert np.abs(tile[:, 0] - tile[:, -1]).mean() < 1.0
    assert tile.std() > 10  # a photo, not a flat colour


def test_texture_pyramid_halves_and_picks_levels_by_scale() -> None:
    tex = make_texture(np.zeros((256, 128, 3), np.uint8))
    assert [lv.shape[:2] for lv in tex.levels[:3]] == [(256, 128), (128, 64), (64, 32)]
    assert tex.level_for(1.0) == 0
    assert tex.level_for(0.26) == 1
    assert tex.level_for(0.24) == 2
    assert tex.level_for(1e-9) == len(tex.levels) - 1


def test_world_quads_are_in_painters_order_with_the_occluder_on_top() -> None:
    world = World(load_scenario("apriltag_obstruction"))
    sweep = world.scenario.occluders[0]
    mid = sweep.start_s + sweep.sweep_s / 2.0
    quads = world.quads(mid, np.array([0.0, 0.0, -6.0]))
    assert [q.role for q in quads] == ["target", "occluder"]
    assert quads[-1].corners_ned[:, 2] == pytest.approx(-sweep.height_m)
    assert [q.role for q in world.quads(sweep.start_s - 0.1, np.array([0.0, 0.0, -6.0]))] == ["target"]


def test_occluder_mid_sweep_lies_on_the_line_of_sight() -> None:
    spec = load_scenario("apriltag_obstruction").occluders[0]
    target, camera = np.array([2.0, 1.0, 0.0]), np.array([0.0, 0.0, -6.0])
    corners = occluder_corners(spec, spec.start_s + spec.sweep_s / 2.0, target, camera)
    assert corners is not None
    centre = corners.mean(axis=0)
    ray = (centre - camera) / np.linalg.norm(centre - camera)
    to_target = (target - camera) / np.linalg.norm(target - camera)
    assert float(ray @ to_target) == pytest.approx(1.0, abs=1e-9)
    assert occluder_corners(spec, spec.start_s + spec.sweep_s + 0.1, target, camera) is None
    assert occluder_corners(spec, spec.start_s + spec.period_s + 0.1, target, camera) is not None


def test_grey_world_has_single_channel_textures() -> None:
    world = World(load_scenario("turtle_sine"), grayscale=True)
    assert world.ground.levels[0].ndim == 2
    assert world.target_quad(0.0).texture.levels[0].ndim == 2


def test_required_scenarios_all_load() -> None:
    names = set(scenario_names())
    assert names >= REQUIRED
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.description


def test_scenario_loads_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.yaml"
    path.write_text("target: {kind: photo, photo: chelsea}\ncamera: {grayscale: true}\n")
    sc = load_scenario(path)
    assert (sc.name, sc.target.photo, sc.camera.grayscale) == ("mine", "chelsea", True)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("target: {kind: teapot}", r"target\.kind: Input should be 'apriltag' or 'photo'"),
        ("camera: {width: 641}", "must be even"),
        ("target: {motion: {center: [500, 0]}}", "outside the ground extent"),
        ("occluders: [{period_s: 1, sweep_s: 4}]", "shorter than sweep_s"),
        ("ground: {colour: red}", r"ground\.colour: Extra inputs are not permitted"),
        ("- just a list", "must be a mapping"),
        ("target: {kind: [unclosed", "cannot read scenario"),
    ],
)
def test_bad_scenario_is_one_clear_line(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=match) as exc:
        load_scenario(path)
    assert "\n" not in str(exc.value)


def test_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nope'.*apriltag_sine"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario("missing/dir/x.yaml")


def test_parse_scenario_accepts_a_mapping() -> None:
    assert parse_scenario({"target": {"tag_id": 5}}).target.tag_id == 5
