"""BoxTracker on real-photo scenes: follows a moving, scaling target; reports failure."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.track import TRACKER_KINDS, BoxTracker, TrackerError, iou
from server.pipeline.types import Box
from tests.pipeline import scenes


@pytest.fixture(scope="module")
def moving() -> list[tuple[np.ndarray, Box]]:
    return list(scenes.sequence(90, motion=scenes.ellipse_motion(rx=90, ry=45)))


# (kind, least mean IoU): the notes measured MOSSE and KCF as the weaker ones.
@pytest.mark.parametrize(
    ("kind", "least_iou"), [("csrt", 0.7), ("kcf", 0.5), ("medianflow", 0.7), ("mosse", 0.5)]
)
def test_follows_a_moving_scaling_photo_target(moving, kind: str, least_iou: float) -> None:
    tracker = BoxTracker(kind)
    tracker.init(moving[0][0], moving[0][1])
    ious, fails = [], 0
    for image, truth in moving[1:]:
        ok, box = tracker.update(image)
        fails += not ok
        ious.append(iou(box, truth))
    assert np.mean(ious) >= least_iou
    assert fails <= 3


def test_downscales_large_targets_and_keeps_boxes_in_full_frame_pixels() -> None:
    frames = list(scenes.sequence(20, target_height_px=240, motion=scenes.ellipse_motion(rx=40, ry=20)))
    tracker = BoxTracker("csrt", max_side_px=96)
    tracker.init(frames[0][0], frames[0][1])
    assert tracker.scale < 0.5
    ious = []
    for image, truth in frames[1:]:
        ok, box = tracker.update(image)
        assert ok
        ious.append(iou(box, truth))
    assert min(ious) > 0.4
    assert np.mean(ious) > 0.65


def test_target_leaving_the_frame_is_a_failure() -> None:
    motion = scenes.linear_motion((320, 240), (900, 240), (1.0, 1.0))
    frames = list(scenes.sequence(40, distractors=(), motion=motion))
    tracker = BoxTracker("csrt")  # MedianFlow, by contrast, sticks to the frame edge
    tracker.init(frames[0][0], frames[0][1])
    results = [tracker.update(image)[0] for image, _ in frames[1:]]
    assert results[0]
    assert not results[-1]


def test_bad_use_raises_our_errors() -> None:
    with pytest.raises(TrackerError, match="unknown tracker"):
        BoxTracker("goturn")
    tracker = BoxTracker("kcf")
    image = scenes.background()
    with pytest.raises(TrackerError, match="before init"):
        tracker.update(image)
    with pytest.raises(TrackerError, match="empty box"):
        tracker.init(image, Box(700, 10, 720, 30))
    tracker.init(image, Box(10, 10, 60, 60))
    tracker.reset()
    assert not tracker.initialized


def test_iou() -> None:
    a = Box(0, 0, 10, 10)
    assert iou(a, a) == pytest.approx(1.0)
    assert iou(a, Box(5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert iou(a, Box(20, 20, 30, 30)) == 0.0
    assert iou(a, None) == 0.0
    assert set(TRACKER_KINDS) == {"csrt", "kcf", "medianflow", "mosse"}
