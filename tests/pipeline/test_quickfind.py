"""Quick re-detection (no SAM): the target's last appearance placed at a DINO peak, verified by DINO.

The detector is faked (its peaks and match_in_box answer from the scene's truth); the correlation that
places the box runs for real on real-photo scenes. The path through the real models is exercised by the
session's re-detection tests and `tar-gcs eval` (gcs.log: "quick hit").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from server.pipeline.quickfind import appearance_crop, look_in_boxes, quick_find, refind_near
from server.pipeline.track import iou
from server.pipeline.types import Box, Frame
from tests.pipeline import scenes

QUERY = np.eye(384, dtype=np.float32)[0]


@dataclass
class PeakDetector:
    """Peaks at given pixels; match_in_box is 0.9 on boxes overlapping `truth` (IoU > 0.5), else 0.2."""

    truth: Box
    at: list[tuple[float, float]]
    asked: list[Box] = field(default_factory=list)

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list[tuple[float, float, float]]:
        return [(x, y, 0.8) for x, y in self.at[:k]]

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        self.asked.append(box)
        return 0.9 if iou(box, self.truth) > 0.5 else 0.2


def _scene(name: str = "cup", angle_deg: float = 0.0, at: tuple[int, int] = (300, 200)):
    obj = scenes.patch(name, 60)
    if angle_deg:
        h, w = obj.shape[:2]
        rot = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, 1.0)
        obj = cv2.warpAffine(obj, rot, (w, h), borderMode=cv2.BORDER_REFLECT)
    image, (box,) = scenes.compose(scenes.background("grass"), [scenes.Placement(obj, *at)])
    assert box is not None
    return Frame(image, 7, 0.0), box


@pytest.fixture(scope="module")
def appearance() -> np.ndarray:
    frame, box = _scene(at=(100, 300))
    crop = appearance_crop(frame.image, box)
    assert crop is not None
    return crop


@pytest.mark.parametrize("angle", [0.0, 30.0, -60.0])
def test_the_target_is_placed_where_it_is_even_turned(appearance: np.ndarray, angle: float) -> None:
    frame, truth = _scene(angle_deg=angle)
    peak = ((truth.x0 + truth.x1) / 2 + 15, (truth.y0 + truth.y1) / 2 - 10)  # a patch cell on the object
    det = PeakDetector(truth, [(500.0, 80.0), peak])  # the strongest peak is on grass
    hit = quick_find(det, frame, QUERY, appearance, accept=0.8)
    assert hit is not None
    assert iou(hit.box, truth) > 0.75
    assert hit.score == pytest.approx(0.9)
    assert hit.ncc >= 0.5


def test_no_hit_when_the_appearance_is_not_there(appearance: np.ndarray) -> None:
    frame, truth = _scene(name="rocket")  # another object where the peak is
    det = PeakDetector(truth, [((truth.x0 + truth.x1) / 2, (truth.y0 + truth.y1) / 2)])
    assert quick_find(det, frame, QUERY, appearance, accept=0.8) is None


def test_no_hit_when_dino_does_not_confirm_the_place(appearance: np.ndarray) -> None:
    frame, truth = _scene()
    det = PeakDetector(Box(0, 0, 10, 10), [((truth.x0 + truth.x1) / 2, (truth.y0 + truth.y1) / 2)])
    tried: list[str] = []
    assert quick_find(det, frame, QUERY, appearance, accept=0.8, tried=tried) is None
    assert det.asked  # the correlation placed a box; DINO refused it
    assert len(tried) == 1  # ...and the miss says so, for the log
    assert tried[0].endswith("match 0.20")


def test_a_placement_on_the_box_to_leave_is_no_answer(appearance: np.ndarray) -> None:
    """A check asks for the target away from its tracked box: a peak placing the anchor there is skipped."""
    frame, truth = _scene()
    centre = ((truth.x0 + truth.x1) / 2, (truth.y0 + truth.y1) / 2)
    det = PeakDetector(truth, [centre])
    tried: list[str] = []
    assert quick_find(det, frame, QUERY, appearance, accept=0.8, away_from=truth, tried=tried) is None
    assert tried[0].endswith("(the tracked box)")
    assert quick_find(det, frame, QUERY, appearance, accept=0.8, away_from=Box(0, 0, 60, 60)) is not None


def test_no_peaks_means_no_work(appearance: np.ndarray) -> None:
    frame, truth = _scene()
    det = PeakDetector(truth, [])
    assert quick_find(det, frame, QUERY, appearance, accept=0.8) is None
    assert det.asked == []


def test_appearance_crop_refuses_slivers_and_is_grey() -> None:
    frame, box = _scene()
    crop = appearance_crop(frame.image, box)
    assert crop is not None
    assert crop.ndim == 2
    assert crop.dtype == np.uint8
    assert appearance_crop(frame.image, Box(10, 10, 14, 60)) is None


def test_refind_near_places_the_anchor_beside_a_failed_trackers_box(appearance: np.ndarray) -> None:
    frame, truth = _scene(angle_deg=30.0)
    last = Box(truth.x0 - 28, truth.y0 + 18, truth.x1 - 38, truth.y1 + 8)  # behind it and a little smaller
    hit = refind_near(frame.image, last, appearance)
    assert hit is not None
    ncc, box = hit
    assert ncc >= 0.7
    assert abs(box.center[0] - truth.center[0]) <= 4
    assert abs(box.center[1] - truth.center[1]) <= 4
    assert box.x1 - box.x0 == pytest.approx(last.x1 - last.x0)  # the tracker's size, not the anchor's


def test_refind_near_finds_a_target_grown_since_the_anchor(appearance: np.ndarray) -> None:
    obj = scenes.patch("cup", 78)  # the anchor was taken at 60 px: 1.3x closer now
    image, (truth,) = scenes.compose(scenes.background("grass"), [scenes.Placement(obj, 300, 200)])
    last = Box(truth.x0 + 10, truth.y0 - 8, truth.x1 + 10, truth.y1 - 8)
    hit = refind_near(image, last, appearance)
    assert hit is not None
    assert iou(hit[1], truth) > 0.7


def test_refind_near_refuses_another_object_and_the_border(appearance: np.ndarray) -> None:
    frame, truth = _scene(name="rocket")
    assert refind_near(frame.image, truth, appearance) is None
    far = Box(600, 440, 640, 480)  # the window cannot hold the anchor's three sizes: nothing placed
    assert refind_near(np.zeros((480, 640, 3), np.uint8), far, appearance) is None


def test_refind_near_on_rendered_frames_finds_the_robot_and_not_grass() -> None:
    """The simulator's 45 px ground robot while the drone sways: the anchor from frame 0 is found beside
    the box of 6 frames earlier; on the grass beside it (no robot) nothing reaches the threshold."""
    from tests.pipeline.sim_scenes import sim_sequence

    seq = list(sim_sequence("turtle_sine", 121, seed=2))
    anchor = appearance_crop(seq[0][0], seq[0][1].grown(-0.2))
    assert anchor is not None
    found = 0
    for i in range(30, 121, 30):
        (_, before), (image, now) = seq[i - 6], seq[i]
        hit = refind_near(image, before, anchor)
        found += hit is not None and iou(hit[1], now) > 0.5
        w = before.x1 - before.x0
        grass = Box(before.x0 + 3 * w, before.y0, before.x1 + 3 * w, before.y1)
        assert refind_near(image, grass, anchor) is None, i
    assert found >= 3


@pytest.mark.parametrize("scenario", ["turtle_obstruction", "apriltag_obstruction"])
def test_a_template_pictures_look_correlates_with_the_rendered_target_above_its_background(
    scenario: str,
) -> None:
    """On tar-sim's own frames (sensor camera, a following drone at 6 m), the template picture the eval
    gives (the texture rotated 20 deg on grey, at its own scale) at the truth box beats every negative box
    (the AprilTag's fine pattern only at the right scale: a look resized to the box's area alone did not)."""
    from server.pipeline.calibration import negative_boxes
    from sim.scenario import load_scenario
    from sim.template import template_image
    from tests.pipeline.sim_scenes import sim_sequence

    picture = template_image(load_scenario(scenario))
    ys, xs = np.nonzero(np.abs(picture[..., 0].astype(int) - 128) > 6)  # the object: not the grey behind it
    look = appearance_crop(picture, Box(float(xs.min()), float(ys.min()), xs.max() + 1.0, ys.max() + 1.0))
    assert look is not None
    wins, seen = 0, 0
    for i, (image, box) in enumerate(sim_sequence(scenario, 60, alt_m=6.0, sensor=True, t0_s=3.0)):
        if i % 6 or box is None:
            continue
        negs = negative_boxes(box, image.shape[1], image.shape[0], seed=i)
        scores = look_in_boxes(image, [box, *negs], look)
        assert np.isfinite(scores[0])
        seen += 1
        wins += bool(scores[0] > np.nanmax(scores[1:]))
    assert seen >= 8
    assert wins >= seen - 1, f"the look beat its background on {wins} of {seen} frames"


def test_look_in_boxes_says_nan_where_the_window_cannot_hold_the_look() -> None:
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    look = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[40:80, 60:100].copy()
    scores = look_in_boxes(
        image, [Box(60, 40, 100, 80), Box(150, 110, 190, 150), Box(-50, -50, -10, -10)], look
    )
    assert scores[0] > 0.9
    assert np.isnan(scores[2])
