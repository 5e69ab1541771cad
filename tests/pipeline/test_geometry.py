"""Geometric template matching (server.pipeline.geometry) and its use in template queries (template_match).

Unit tests on synthetic scenes (a real textured photo warped by a known homography into a cluttered
frame), then the real photos of Debian's opencv-doc (tests/pipeline/opencv_data.py): box.png in
box_in_scene.png against hand-checked truth, graf1 -> graf3 against the package's own true homography, and
scenes without the box. The TemplateFinder's rule is tested with a fake detector (appearance fallback)
here and with the real models through `tar-gcs detect` in test_cli_detect.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data

from server.pipeline.detect import Detection, QueryEncoding
from server.pipeline.geometry import GeometryMatcher
from server.pipeline.template_match import TemplateFinder, TemplateQuery, confirm
from server.pipeline.track import iou as box_iou
from server.pipeline.types import Box, Frame, Mask
from tests.pipeline import opencv_data, scenes

# A known view of the template: rotated, scaled, with some perspective (template px -> frame px).
H_TRUE = np.array([[0.55, -0.18, 250.0], [0.16, 0.6, 120.0], [2e-4, -1e-4, 1.0]])


def _textured() -> np.ndarray:
    """A planar, textured picture: the astronaut photo's flag-and-shuttle corner, 300x260 RGB."""
    return np.ascontiguousarray(skimage.data.astronaut()[0:260, 200:500])


def _clutter() -> np.ndarray:
    """A 640x480 frame of gravel with real-photo objects (no astronaut) in it."""
    placed = [
        scenes.Placement(scenes.patch("cat", 170), 20, 280),
        scenes.Placement(scenes.patch("cup", 140), 480, 20),
    ]
    image, _ = scenes.compose(scenes.background("gravel"), placed)
    return image


def _warp_into(frame: np.ndarray, picture: np.ndarray, hom: np.ndarray) -> tuple[np.ndarray, Box]:
    """The picture warped by `hom` over `frame`, and the true box of its projected corners."""
    h, w = picture.shape[:2]
    size = (frame.shape[1], frame.shape[0])
    warped = cv2.warpPerspective(picture, hom, size, flags=cv2.INTER_LINEAR)
    inside = cv2.warpPerspective(np.full((h, w), 255, np.uint8), hom, size, flags=cv2.INTER_NEAREST) > 0
    out = frame.copy()
    out[inside] = warped[inside]
    quad = cv2.perspectiveTransform(np.float32([[0, 0], [w, 0], [w, h], [0, h]])[None], hom)[0]
    return out, Box(*quad.min(axis=0).tolist(), *quad.max(axis=0).tolist())


@pytest.fixture(scope="module")
def data() -> Path:
    return opencv_data.opencv_data_dir()


# ---- synthetic -------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["sift", "orb"])
def test_warped_picture_found_in_clutter(method: str) -> None:
    frame, truth = _warp_into(_clutter(), _textured(), H_TRUE)
    matcher = GeometryMatcher(method=method)
    found = matcher.match(matcher.features(_textured()), frame)
    assert found is not None
    assert matcher.accepted(found)
    assert box_iou(found.box, truth) >= 0.8
    assert found.inliers >= 10
    assert 0.0 < found.inlier_ratio <= 1.0
    assert found.method == method
    assert found.ms > 0


def test_scene_without_the_picture_has_no_match() -> None:
    matcher = GeometryMatcher(method="sift")
    found = matcher.match(matcher.features(_textured()), _clutter())
    assert not matcher.accepted(found)


def test_plain_picture_has_no_geometric_evidence() -> None:
    plain = np.full((200, 240, 3), (90, 140, 200), np.uint8)
    plain[:, :, 0] = np.linspace(60, 120, 240, dtype=np.uint8)[None, :]  # a smooth gradient: no corners
    matcher = GeometryMatcher(method="sift")
    feats = matcher.features(plain)
    assert feats.keypoints("sift") < 5
    frame, _ = _warp_into(_clutter(), plain, H_TRUE)
    assert matcher.match(feats, frame) is None


def test_mirrored_view_is_refused() -> None:
    # A mirror image is no view of a rigid object; a homography that mirrors must not pass the checks.
    picture = _textured()
    flip = np.array([[-1.0, 0, picture.shape[1]], [0, 1, 0], [0, 0, 1]])
    frame, _ = _warp_into(_clutter(), picture[:, ::-1].copy(), H_TRUE)
    matcher = GeometryMatcher(method="sift")
    feats = matcher.features(picture)
    assert not matcher._plausible(H_TRUE @ flip, feats.corners_xy, 640 * 480)
    assert matcher._plausible(H_TRUE, feats.corners_xy, 640 * 480)
    assert not matcher.accepted(matcher.match(feats, frame))


def test_object_mask_limits_keypoints_and_corners() -> None:
    picture = _textured()
    mask = np.zeros(picture.shape[:2], bool)
    mask[40:200, 60:260] = True
    matcher = GeometryMatcher(method="orb")
    full, part = matcher.features(picture), matcher.features(picture, mask)
    assert 0 < part.keypoints("orb") < full.keypoints("orb")
    assert np.allclose(part.corners_xy, [[60, 40], [260, 40], [260, 200], [60, 200]])
    pts = part.sets["orb"].points_xy
    assert np.all((pts[:, 0] >= 55) & (pts[:, 0] <= 265) & (pts[:, 1] >= 35) & (pts[:, 1] <= 205))


def test_auto_switches_to_orb_when_sift_is_over_budget_twice_in_a_row_and_reset_returns() -> None:
    matcher = GeometryMatcher(method="auto")
    matcher.pace(1e-6)  # a budget no extraction keeps
    feats = matcher.features(_textured())
    assert feats.keypoints("sift") > 0
    assert feats.keypoints("orb") > 0
    assert matcher.current_method == "sift"
    matcher.match(feats, _clutter())
    assert matcher.current_method == "sift"  # one slow extraction may be the first call's set-up
    matcher.match(feats, _clutter())
    assert matcher.current_method == "orb"
    matcher.reset()
    assert matcher.current_method == "sift"
    matcher.match(feats, _clutter())  # the count starts again after a reset
    assert matcher.current_method == "sift"


def test_one_slow_sift_extraction_between_fast_ones_keeps_sift() -> None:
    matcher = GeometryMatcher(method="auto")
    matcher.pace(1e-6)
    feats = matcher.features(_textured())
    matcher.match(feats, _clutter())  # over the 1 ns budget
    matcher.pace(1e9)
    matcher.match(feats, _clutter())  # within it: the count starts again
    matcher.pace(1e-6)
    matcher.match(feats, _clutter())
    assert matcher.current_method == "sift"


def test_sift_budget_follows_the_reported_model_pass_and_there_is_none_before_one() -> None:
    matcher = GeometryMatcher(method="auto")
    feats = matcher.features(_textured())
    assert matcher.budget_ms is None
    for _ in range(3):  # no model pass reported: nothing to weigh SIFT against, it stays
        matcher.match(feats, _clutter())
    assert matcher.current_method == "sift"
    matcher.pace(1e6)  # the model's pass is slow: SIFT is well within a pass of it
    assert matcher.budget_ms == 1e6
    for _ in range(3):
        matcher.match(feats, _clutter())
    assert matcher.current_method == "sift"
    matcher.pace(float("nan"))  # not a measurement: ignored
    matcher.pace(1e-3)  # a model pass of a microsecond: SIFT costs more, twice in a row -> ORB
    assert matcher.budget_ms == 1e-3
    matcher.match(feats, _clutter())
    matcher.match(feats, _clutter())
    assert matcher.current_method == "orb"
    half = GeometryMatcher(method="auto", budget_ratio=0.5)
    half.pace(10.0)
    assert half.budget_ms == 5.0


def test_large_frames_are_downscaled_and_boxes_stay_in_frame_pixels() -> None:
    frame, truth = _warp_into(_clutter(), _textured(), H_TRUE)
    big = cv2.resize(frame, None, fx=2.5, fy=2.5, interpolation=cv2.INTER_LINEAR)
    matcher = GeometryMatcher(method="sift", max_side_px=640)
    found = matcher.match(matcher.features(_textured()), big)
    scaled = Box(truth.x0 * 2.5, truth.y0 * 2.5, truth.x1 * 2.5, truth.y1 * 2.5)
    assert found is not None
    assert box_iou(found.box, scaled) >= 0.8


def test_bad_images_raise_value_error() -> None:
    matcher = GeometryMatcher(method="orb")
    with pytest.raises(ValueError, match="template must be an HxWx3 uint8"):
        matcher.features(np.zeros((20, 20), np.uint8))
    with pytest.raises(ValueError, match="frame must be an HxWx3 uint8"):
        matcher.match(matcher.features(_textured()), np.zeros((20, 20, 3), np.float32))
    with pytest.raises(ValueError, match="method must be one of"):
        GeometryMatcher(method="surf")


def test_confirm_a_candidate_box() -> None:
    frame, truth = _warp_into(_clutter(), _textured(), H_TRUE)
    matcher = GeometryMatcher(method="sift")
    feats = matcher.features(_textured())
    ok = confirm(matcher, feats, frame, truth)
    assert ok is not None
    assert box_iou(ok.box, truth) >= 0.8
    assert confirm(matcher, feats, frame, Box(20, 280, 200, 450)) is None  # the cat, not the picture


# ---- the TemplateFinder's rule with a fake detector ------------------------------------------------


@dataclass
class _FakeDetector:
    """Candidates and box descriptors as given; the rule is what is tested, not the models."""

    cands: list[Detection]
    box_sim: dict[tuple, float]
    threshold: float = 0.5
    margin: float = 0.02

    def candidates(self, frame: Frame, queries: np.ndarray) -> list[Detection]:
        return self.cands

    def describe_box(self, frame: Frame, box: Box, inset: float = 0.15) -> np.ndarray:
        s = self.box_sim.get(tuple(round(v) for v in box.as_list()), 0.3)
        return np.array([s, np.sqrt(1 - s * s)], np.float32)

    def describe_region(self, frame: Frame, box: Box) -> QueryEncoding:
        mask = Mask(box.mask(frame.width, frame.height), 0.9)
        return QueryEncoding(np.array([0.6, 0.8], np.float32), mask, mask.box(), 0.9)

    def reset(self) -> None:
        pass


def _det(box: Box, score: float, runner_up: float | None = None) -> Detection:
    mask = Mask(box.mask(640, 480), 0.9)
    return Detection(box, mask, score, 0, runner_up)


def _query(picture: np.ndarray, matcher: GeometryMatcher) -> TemplateQuery:
    enc = type("Enc", (), {"queries": lambda self: np.array([[1.0, 0.0]], np.float32), "object_mask": None})()
    return TemplateQuery(enc, matcher.features(picture))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("cands", "box_sim", "evidence"),
    [
        # A region that stands out from the frame's background: appearance answers.
        ([_det(Box(100, 100, 200, 200), 0.7)], {(100, 100, 200, 200): 0.7}, "appearance"),
        # The best region covers most of the frame: refused, whatever its similarity.
        ([_det(Box(0, 0, 640, 400), 0.8)], {(0, 0, 640, 400): 0.8}, "none"),
        # Similar enough, but no more than the rest of the frame: not an answer.
        ([_det(Box(100, 100, 200, 200), 0.7)], {}, "none"),
        # Below the detector's threshold.
        ([_det(Box(100, 100, 200, 200), 0.4)], {(100, 100, 200, 200): 0.7}, "none"),
        ([], {}, "none"),
    ],
)
def test_finder_rule_without_geometry(cands: list[Detection], box_sim: dict, evidence: str) -> None:
    plain = np.full((120, 120, 3), 128, np.uint8)
    matcher = GeometryMatcher(method="orb")
    finder = TemplateFinder(_FakeDetector(cands, box_sim), matcher)  # type: ignore[arg-type]
    answer = finder.find(Frame(_clutter(), 0, 0.0), _query(plain, matcher))
    assert answer.evidence == evidence
    assert (answer.box is None) == (evidence == "none")
    assert 0.0 <= answer.score <= 1.0
    assert "too plain" in answer.reason
    if evidence == "none":
        assert answer.reason.startswith("not found")


@pytest.mark.parametrize("with_region", [True, False])
def test_finder_geometric_answer_takes_the_region_holding_the_matches(with_region: bool) -> None:
    frame, truth = _warp_into(_clutter(), _textured(), H_TRUE)
    region = Box(truth.x0 - 4, truth.y0 - 6, truth.x1 + 5, truth.y1 + 3)
    cands = [_det(Box(20, 280, 200, 450), 0.8), _det(region, 0.6)] if with_region else []
    matcher = GeometryMatcher(method="sift")
    finder = TemplateFinder(_FakeDetector(cands, {}), matcher)  # type: ignore[arg-type]
    answer = finder.find(Frame(frame, 0, 0.0), _query(_textured(), matcher))
    assert answer.evidence == "geometry"
    assert answer.score >= matcher.accept
    assert answer.geo is not None
    assert answer.reason.startswith("geometry: ")
    if with_region:  # the SAM region around the matches, not the better-scoring cat
        assert answer.box == region
        assert answer.similarity == pytest.approx(0.6)
    else:  # the projected picture, SAM's mask in it
        assert box_iou(answer.box, truth) >= 0.8
        assert answer.mask is not None
        assert answer.similarity == pytest.approx(0.6)


# ---- real photos (opencv-doc) ----------------------------------------------------------------------


@pytest.mark.parametrize("method", ["sift", "orb"])
def test_box_found_in_box_in_scene(data: Path, method: str) -> None:
    template = opencv_data.read_rgb(data / "box.png")
    truth = opencv_data.box_truth((template.shape[1], template.shape[0]))
    matcher = GeometryMatcher(method=method)
    found = matcher.match(matcher.features(template), opencv_data.read_rgb(data / "box_in_scene.png"))
    assert found is not None
    assert matcher.accepted(found)
    assert box_iou(found.box, truth) >= 0.8


@pytest.mark.parametrize("crop", [(0, 0, 800, 640), (250, 150, 550, 450)])
def test_graf1_crop_found_in_graf3_by_the_true_homography(
    data: Path, crop: tuple[int, int, int, int]
) -> None:
    x0, y0, x1, y1 = crop
    hom = opencv_data.graf_homography(data)
    corners = np.float32([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    quad = cv2.perspectiveTransform(corners[None], hom)[0]
    scene = opencv_data.read_rgb(data / "graf3.png")
    truth = Box(*quad.min(axis=0).tolist(), *quad.max(axis=0).tolist()).clipped(
        scene.shape[1], scene.shape[0]
    )
    matcher = GeometryMatcher(method="sift")
    found = matcher.match(matcher.features(opencv_data.read_rgb(data / "graf1.png")[y0:y1, x0:x1]), scene)
    assert found is not None
    assert matcher.accepted(found)
    assert box_iou(found.box, truth) >= 0.8


@pytest.mark.parametrize("scene", opencv_data.NEGATIVE_SCENES)
def test_box_not_found_where_it_is_not(data: Path, scene: str) -> None:
    matcher = GeometryMatcher(method="sift")
    feats = matcher.features(opencv_data.read_rgb(data / "box.png"))
    assert not matcher.accepted(matcher.match(feats, opencv_data.read_rgb(data / scene)))


# ---- the a-contrario score -------------------------------------------------------------------------


def test_nfa_falls_with_agreeing_matches_and_rises_with_chance() -> None:
    from server.pipeline.acontrario import nfa

    assert nfa(100, 30, 1e-3) < nfa(100, 10, 1e-3) < nfa(100, 6, 1e-3)
    assert nfa(100, 10, 1e-4) < nfa(100, 10, 1e-2)
    # 5 of 100 random matches agreeing is what chance gives: no evidence (NFA far above 1).
    assert nfa(100, 5, 1e-2) > 1.0
    assert nfa(50, 20, 1.0) == 50.0
