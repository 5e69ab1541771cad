"""BoxTracker on real-photo scenes and simulator renders: follows a moving target, reports failure."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.track import (
    TRACKER_KINDS,
    BoxTracker,
    TrackerError,
    csrt_grid_side,
    has_colour,
    iou,
    is_fft_friendly,
)
from server.pipeline.types import Box
from tests.pipeline import scenes
from tests.pipeline.sim_scenes import sim_sequence


@pytest.fixture(scope="module")
def moving() -> list[tuple[np.ndarray, Box]]:
    return list(scenes.sequence(90, motion=scenes.ellipse_motion(rx=90, ry=45)))


def _track(tracker: BoxTracker, frames: list) -> tuple[list[bool], list[Box | None]]:
    tracker.init(frames[0][0], frames[0][1])
    oks, boxes = [], []
    for image, _ in frames[1:]:
        ok, box = tracker.update(image)
        oks.append(ok)
        boxes.append(box)
    return oks, boxes


# (kind, least mean IoU): the notes measured MOSSE and KCF as the weaker ones.
@pytest.mark.parametrize(
    ("kind", "least_iou"), [("csrt", 0.75), ("kcf", 0.5), ("medianflow", 0.7), ("mosse", 0.5)]
)
def test_follows_a_moving_scaling_photo_target(moving, kind: str, least_iou: float) -> None:
    oks, boxes = _track(BoxTracker(kind), moving)
    assert np.mean([iou(b, t) for b, (_, t) in zip(boxes, moving[1:], strict=True)]) >= least_iou
    assert oks.count(False) <= 3


# The simulator's scenes as a following drone sees them: grey AprilTag and grey photographed cup (it turns
# as it moves) on grass, and the colour cup on gravel among look-alikes.
@pytest.mark.parametrize(
    ("scenario", "least_iou"), [("apriltag_sine", 0.85), ("turtle_sine", 0.75), ("distractors", 0.75)]
)
def test_default_tracker_follows_simulator_targets_without_size_or_centre_bias(
    scenario: str, least_iou: float
) -> None:
    frames = list(sim_sequence(scenario, 90))
    oks, boxes = _track(BoxTracker(), frames)
    truths = [t for _, t in frames[1:]]
    assert all(oks)
    assert np.mean([iou(b, t) for b, t in zip(boxes, truths, strict=True)]) >= least_iou
    width_ratio = np.median([(b.x1 - b.x0) / (t.x1 - t.x0) for b, t in zip(boxes, truths, strict=True)])
    centre_px = np.median(
        [np.hypot(*np.subtract(b.center, t.center)) for b, t in zip(boxes, truths, strict=True)]
    )
    assert 0.9 <= width_ratio <= 1.12
    assert centre_px < 4.0


def test_default_tracker_fails_while_an_occluder_covers_the_target() -> None:
    frames = list(sim_sequence("apriltag_obstruction", 75, t0_s=8.5))
    oks, _ = _track(BoxTracker(), frames)
    hidden = [ok for ok, (_, truth) in zip(oks, frames[1:], strict=True) if truth is None]
    first_hidden = next(i for i, (_, truth) in enumerate(frames) if truth is None)
    assert len(hidden) >= 20
    assert all(oks[: first_hidden - 1])
    assert hidden.count(False) >= 0.8 * len(hidden)


def test_downscales_large_targets_and_keeps_boxes_in_full_frame_pixels() -> None:
    frames = list(scenes.sequence(20, target_height_px=240, motion=scenes.ellipse_motion(rx=40, ry=20)))
    tracker = BoxTracker("csrt")
    oks, boxes = _track(tracker, frames)
    assert tracker.scale < 0.5
    assert all(oks)
    ious = [iou(b, t) for b, (_, t) in zip(boxes, frames[1:], strict=True)]
    assert min(ious) > 0.4
    assert np.mean(ious) > 0.65


@pytest.mark.parametrize("side_px", [30, 50, 59, 80, 130, 240])
def test_csrt_scale_is_near_the_bound_and_fft_friendly(side_px: int) -> None:
    image = scenes.background()
    tracker = BoxTracker("csrt", max_side_px=64)
    tracker.init(image, Box(100, 100, 100 + side_px, 100 + side_px))
    bound = min(1.0, 64 / side_px)
    assert 0.85 * bound - 1e-9 <= tracker.scale <= bound
    rect_side = round((100 + side_px) * tracker.scale) - round(100 * tracker.scale)
    assert is_fft_friendly(csrt_grid_side(rect_side, rect_side))


def test_fft_and_colour_helpers() -> None:
    assert [n for n in range(30, 41) if is_fft_friendly(n)] == [30, 32, 36, 40]
    assert not is_fft_friendly(0)
    # OpenCV's arithmetic for a 59x60 box with padding 2: (59 + 2 * 59.5) -> 178x179 px, 4 px cells.
    assert csrt_grid_side(59, 60, padding=2.0) == 44
    grey = np.repeat(scenes.background()[:, :, 1:2], 3, axis=2)
    assert not has_colour(grey)
    assert has_colour(scenes.background())


def test_target_leaving_the_frame_is_a_failure() -> None:
    motion = scenes.linear_motion((320, 240), (900, 240), (1.0, 1.0))
    frames = list(scenes.sequence(40, distractors=(), motion=motion))
    oks, _ = _track(BoxTracker("csrt"), frames)  # MedianFlow, by contrast, sticks to the frame edge
    assert oks[0]
    assert not oks[-1]


def test_bad_use_raises_our_errors() -> None:
    with pytest.raises(TrackerError, match="unknown tracker"):
        BoxTracker("goturn")
    with pytest.raises(TrackerError, match="max_side_px"):
        BoxTracker("csrt", max_side_px=8)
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
