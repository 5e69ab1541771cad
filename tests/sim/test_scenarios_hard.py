"""The hard scenarios (issue 13) do what their YAML says, every scenario validates, and the truth's
distractor boxes are where the render puts the distractors."""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from sim.camera import DronePose, PinholeCamera, Renderer
from sim.cli import run_loop, wind_model
from sim.motion import MotionSpec, pose_at
from sim.scenario import Scenario, load_scenario, parse_scenario, scenario_names
from sim.truth import TruthPublisher, distractor_boxes
from sim.world import World

TIMES = np.arange(0.0, 120.0, 0.05)


def _path(spec: MotionSpec) -> np.ndarray:
    return np.array([pose_at(spec, t)[:2] for t in TIMES])


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_validates(name: str) -> None:
    sc = load_scenario(name)
    assert sc.description


def test_lookalikes_are_the_target_model_and_each_passes_within_a_metre() -> None:
    sc = load_scenario("turtle_lookalikes")
    target = _path(sc.target.motion)
    assert len(sc.distractors) >= 2
    for d in sc.distractors:
        assert (d.kind, d.photo, d.size_m) == (sc.target.kind, sc.target.photo, sc.target.size_m)
        gap = np.linalg.norm(_path(d.motion) - target, axis=1)
        passes = np.flatnonzero((gap[1:-1] <= gap[:-2]) & (gap[1:-1] <= gap[2:]) & (gap[1:-1] < 1.0))
        assert len(passes) >= 2  # repeatedly within 1 m in two minutes
        assert gap.min() > 0.6  # centre to centre: the 0.5 m robots pass, they do not overlap
    assert sc.camera.grayscale  # the recolouring is invisible: only motion tells them apart


def test_long_occlusion_hides_the_moving_target_for_8_s() -> None:
    sc = load_scenario("turtle_long_occlusion")
    renderer = Renderer(World(sc, grayscale=True), PinholeCamera(sc.camera))
    visible = []
    for t in TIMES:
        n, e, _ = renderer.world.target_pose(t)
        visible.append(renderer.observe(DronePose(n, e, -5.0, 0.0), t).visible)  # the drone right above it
    edges = np.flatnonzero(np.diff(np.array(visible, int)))
    spans = [(TIMES[a + 1], TIMES[b + 1]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    assert len(spans) >= 3
    for start, end in spans:
        assert end - start == pytest.approx(8.0, abs=0.2)
        moved = math.dist(pose_at(sc.target.motion, start)[:2], pose_at(sc.target.motion, end)[:2])
        assert moved > 1.0  # it keeps going while hidden


def test_fast_target_reaches_1_5_m_s_stops_and_turns_sharply() -> None:
    sc = load_scenario("turtle_fast")
    path = _path(sc.target.motion)
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / 0.05
    assert speed.max() == pytest.approx(1.5, abs=0.01)
    stopped = speed < 1e-6
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, stopped.astype(int), 0])))[::2] * 0.05
    assert runs.max() >= 0.9  # 1 s stops at the corners
    pts = np.array(sc.target.motion.points)
    legs = np.roll(pts, -1, axis=0) - pts
    turns = [
        math.degrees(abs(math.atan2(a[0] * b[1] - a[1] * b[0], np.dot(a, b))))
        for a, b in zip(legs, np.roll(legs, -1, 0), strict=True)
    ]
    assert min(turns) >= 90.0


def test_polyline_needs_two_distinct_points() -> None:
    with pytest.raises(ValidationError):
        MotionSpec(kind="polyline", points=((0.0, 0.0),))
    with pytest.raises(ValidationError):
        MotionSpec(kind="polyline", points=((0.0, 0.0), (0.0, 0.0)))


def test_wind_is_seeded_and_optional() -> None:
    sc = load_scenario("turtle_fast")
    a, b, c = wind_model(sc), wind_model(sc), wind_model(sc, seed=1)
    assert None not in (a, b, c)
    sa, sb, sc_ = ([w.sample(0.01) for _ in range(200)] for w in (a, b, c))
    assert sa == sb
    assert sa != sc_
    assert np.mean(sa, axis=0)[:2] == pytest.approx((1.0, 1.5), abs=1.0)
    assert wind_model(load_scenario("apriltag_sine")) is None


def _tags_scene() -> Scenario:
    """Opaque AprilTag distractors (their drawn pixels fill their corners' box), one moving, and one far
    away; the target out of view (it would cover them)."""
    return parse_scenario({
        "target": {"kind": "apriltag", "tag_id": 0, "size_m": 0.5, "motion": {"center": [9.0, 9.0]}},
        "distractors": [
            {"kind": "apriltag", "tag_id": 1, "size_m": 0.5, "yaw_deg": 30.0,
             "motion": {"center": [1.0, 1.2]}},
            {"kind": "apriltag", "tag_id": 2, "size_m": 0.4, "motion": {"center": [-1.2, -0.8]}},
            {"kind": "apriltag", "tag_id": 3, "size_m": 0.5, "face_motion": True,
             "motion": {"kind": "circle", "center": [0.0, 0.0], "radius_m": 1.6, "speed_m_s": 0.5}},
            {"kind": "apriltag", "tag_id": 4, "motion": {"center": [30.0, 30.0]}},
        ],
        "camera": {"noise_std": 0.0, "grayscale": True},
    })  # fmt: skip


def _drawn_box(sc: Scenario, index: int, pose: DronePose, t: float) -> tuple[float, ...] | None:
    """The bounding box of the pixels that distractor `index`, alone in the world, changes in the render
    (None: none); alone, since another drawn later may cover part of it."""
    alone = sc.model_copy(update={"distractors": [sc.distractors[index]]})
    without = sc.model_copy(update={"distractors": []})
    a = Renderer(World(alone, grayscale=True), PinholeCamera(sc.camera)).render(pose, t)[0][..., 0]
    b = Renderer(World(without, grayscale=True), PinholeCamera(sc.camera)).render(pose, t)[0][..., 0]
    ys, xs = np.nonzero(np.abs(a.astype(int) - b.astype(int)) > 8)
    return None if not len(xs) else (xs.min(), ys.min(), xs.max(), ys.max())


@pytest.mark.parametrize(
    "pose", [DronePose(0.0, 0.0, -5.0, 0.0), DronePose(0.4, -0.3, -4.0, 70.0, 3.0, -4.0)]
)
@pytest.mark.parametrize("t", [0.0, 7.3])
def test_distractor_boxes_are_where_the_render_draws_them(pose: DronePose, t: float) -> None:
    sc = _tags_scene()
    boxes = distractor_boxes(World(sc, grayscale=True), PinholeCamera(sc.camera), pose, t)
    assert [b["id"] for b in boxes] == [0, 1, 2, 3]
    assert boxes[3]["box"] is None  # 30 m away: out of the image
    for b in boxes[:3]:
        drawn = _drawn_box(sc, b["id"], pose, t)
        assert drawn is not None
        # an opaque quad: its drawn pixels span its projected corners' box, to the pixel's rounding
        np.testing.assert_allclose(drawn, b["box"], atol=1.5)


def test_lookalike_boxes_hold_the_drawn_robots() -> None:
    sc = load_scenario("turtle_lookalikes").model_copy()
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"noise_std": 0.0})})
    t = 29.3  # the head-on look-alike (id 0) passes 0.65 m from the target
    n, e, _ = pose_at(sc.target.motion, t)
    pose = DronePose(n, e, -5.0, 0.0)
    box = distractor_boxes(World(sc, grayscale=True), PinholeCamera(sc.camera), pose, t)[0]["box"]
    drawn = _drawn_box(sc, 0, pose, t)
    assert box is not None
    assert drawn is not None
    # a photo with a cut-out: what is drawn lies inside the box of its quad's corners and fills a good part
    # of it (an ellipse in a quad turned by its heading: the corners' box is the looser)
    assert np.all(np.asarray(drawn[:2]) >= np.asarray(box[:2]) - 1)
    assert np.all(np.asarray(drawn[2:]) <= np.asarray(box[2:]) + 1)
    assert (drawn[2] - drawn[0]) * (drawn[3] - drawn[1]) > 0.4 * (box[2] - box[0]) * (box[3] - box[1])


@dataclass
class _State:
    position_ned_m: tuple[float, float, float] = (0.0, 1.0, -5.0)
    yaw_deg: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0


class _Vehicle:
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def state(self) -> _State:
        return _State()


class _Sink:
    def push(self, image: np.ndarray, frame: int | None = None) -> bool:
        return True


def test_truth_records_carry_every_distractor_and_the_exposure(tmp_path: Path) -> None:
    path = tmp_path / "truth.jsonl"
    with TruthPublisher(path, None) as truth:
        run_loop(load_scenario("turtle_lookalikes"), _Vehicle(), truth, threading.Event(), fps=10.0,
                 video=_Sink(), duration_s=0.5)  # fmt: skip
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert records
    for rec in records:
        assert [d["id"] for d in rec["distractors"]] == [0, 1, 2]
        assert rec["distractors"][0]["box"] is not None  # the head-on robot starts 1.2 m east, in view
        assert rec["sensor"]["exposure_ms"] > 0.0
        assert rec["sensor"]["gain"] >= 1.0
