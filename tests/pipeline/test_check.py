"""The check job's box refit (TrackPolicy.refit_box): the tracked box refitted to SAM's mask of its object.

The detector is faked (a SAM mask where the test puts it; DINO matches from the scene's truth); the catch-up
tracker runs for real on the scene's frames, as the session's worker runs it.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.calibration import Calibration
from server.pipeline.jobs import run_job
from server.pipeline.policy import TrackPolicy
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Frame, Mask
from server.pipeline.worker import FrameBuffer, Job, Result, caught_up
from tests.pipeline import scenes

MOTION = scenes.linear_motion((200, 240), (400, 240), (1.0, 1.0))
HOLDS = Calibration(0.55, 0.2, 0.1, 0.3, 5, 20, np.zeros((0, 4), np.float32))  # 0.5 passes, 0.25 fails


class _MaskAt:
    """DINO matches a box on `truth` (IoU > 0.7) at `fit`, one overlapping it at `tracked`, the ground (no
    overlap: the negatives) at 0.2; SAM's mask is `mask_box`."""

    def __init__(self, truth: Box, mask_box: Box, tracked: float = 0.5, fit: float = 0.7) -> None:
        self.truth, self.mask_box, self.tracked, self.fit, self.segmented = truth, mask_box, tracked, fit, 0

    def describe_box(self, frame: Frame, box: Box) -> np.ndarray:
        return np.ones(4, np.float32) / 2.0

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        overlap = iou(box, self.truth)
        return self.fit if overlap > 0.7 else self.tracked if overlap > 0.0 else 0.2

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool:
        return False

    def segment_box(self, frame: Frame, box: Box) -> Mask:
        self.segmented += 1
        return Mask(self.mask_box.mask(frame.width, frame.height), 0.95)


def _check(det: _MaskAt, box: Box, refit: bool, cal: Calibration = HOLDS) -> tuple[Result, list[Box]]:
    seq = list(scenes.sequence(12, distractors=(), motion=MOTION))
    frames = [Frame(image, i, i / 30.0, i / 30.0) for i, (image, _) in enumerate(seq)]
    buf = FrameBuffer(90)
    for f in frames:
        buf.append(f)
    job = Job("check", 0, frames[8], box=box, query_vec=np.ones(4, np.float32) / 2.0, accept=0.6,
              drift=True, calibration=cal)  # fmt: skip
    result = run_job(job, det, TrackPolicy(refit_box=refit))
    return caught_up(result, job, buf, lambda: BoxTracker("csrt"), 6), [t for _, t in seq]


def _truth() -> Box:
    return [t for _, t in scenes.sequence(12, distractors=(), motion=MOTION)][8]


def _shrunk(t: Box) -> Box:
    """The tracker's box after its scale drifted: the target's centre, 80 % of its size (IoU 0.64)."""
    (cx, cy), hw, hh = t.center, 0.4 * (t.x1 - t.x0), 0.4 * (t.y1 - t.y0)
    return Box(cx - hw, cy - hh, cx + hw, cy + hh)


def test_a_passed_check_refits_a_drifted_box_to_its_objects_mask_and_carries_it_to_now() -> None:
    t = _truth()
    det = _MaskAt(t, t)
    result, truth = _check(det, _shrunk(t), refit=True)
    assert result.refit
    assert result.box == t
    assert result.box_score == pytest.approx(0.5)  # the session judges the check on the tracked box
    assert result.tracker is not None  # restarted on the job's frame at the mask's box, caught up
    assert result.tracked_to == 11
    assert iou(result.tracker.box, truth[11]) > 0.6


def test_a_refit_a_little_less_alike_than_the_tracked_box_is_taken() -> None:
    """A box's match pools its inset interior, so the tighter tracked box scores a little higher (0.96 vs
    0.96, 0.84 vs 0.83 on real footage); the refit is judged by the target's model, not by that race."""
    t = _truth()
    result, _ = _check(_MaskAt(t, t, tracked=0.55, fit=0.54), _shrunk(t), refit=True)
    assert result.refit
    assert result.box == t


@pytest.mark.parametrize(
    ("why", "mask_off", "tracked", "fit"),
    [
        ("off", 0.0, 0.5, 0.7),
        ("another object", 200.0, 0.5, 0.7),  # the mask's box barely overlaps the tracked box
        ("unlike the target", 0.0, 0.5, 0.3),  # the mask's box is likelier background (a hand, an arm)
        ("the check fails", 0.0, 0.25, 0.7),  # a failing box is no target to refit
    ],
)
def test_no_refit(why: str, mask_off: float, tracked: float, fit: float) -> None:
    t = _truth()
    det = _MaskAt(t, Box(t.x0 + mask_off, t.y0, t.x1 + mask_off, t.y1), tracked, fit)
    result, _ = _check(det, _shrunk(t), refit=why != "off")
    assert not result.refit
    assert result.tracker is None
    assert result.box is None
    if why in ("off", "the check fails"):
        assert det.segmented == 0  # no SAM embedding spent


@pytest.mark.parametrize(("fit", "refit"), [(0.9, True), (0.24, False)])
def test_before_any_verified_view_a_refit_must_stand_out_of_its_frame_as_a_re_detection(
    fit: float, refit: bool
) -> None:
    """No positives yet (a first check): the tracked box passes by standing out of its frame's negatives
    (0.2) at loss_confidence; its refit must stand out as a re-detection's region must, at
    accept_confidence: 0.24 beats every negative but not by the margin that 0.9 asks."""
    t = _truth()
    det = _MaskAt(t, t, tracked=0.5, fit=fit)
    first = Calibration(0.0, 0.0, 0.1, -1.0, 0, 0, np.zeros((0, 4), np.float32))
    result, _ = _check(det, _shrunk(t), refit=True, cal=first)
    assert result.refit is refit
