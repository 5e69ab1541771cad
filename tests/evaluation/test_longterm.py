"""Long-term tracking metrics on small sequences whose values are computed by hand in the comments."""

from __future__ import annotations

import numpy as np
import pytest

from server.evaluation.longterm import (
    SequenceRecord,
    box_iou,
    false_adoptions,
    long_term,
    precision_at,
    redetection_frames,
    success_auc,
    success_curve,
    summarise,
)

T = (0.0, 0.0, 10.0, 10.0)  # a 10x10 truth box
HALF = (0.0, 0.0, 10.0, 5.0)  # inside T, half its area: IoU 0.5
SHIFT = (5.0, 0.0, 15.0, 10.0)  # T shifted 5 px: inter 50, union 150, IoU 1/3
AWAY = (100.0, 100.0, 110.0, 110.0)  # IoU 0, centre 127 px away


def rec(truth, boxes, conf=None, fps=10.0) -> SequenceRecord:
    return SequenceRecord.from_frames(truth, boxes, conf or [None] * len(truth), fps)


@pytest.mark.parametrize(
    ("a", "b", "want"),
    [(T, T, 1.0), (T, HALF, 0.5), (T, SHIFT, 1 / 3), (T, AWAY, 0.0), (T, None, 0.0), (None, None, 0.0)],
)
def test_iou(a, b, want):
    assert rec([a], [b]).iou()[0] == pytest.approx(want)


def test_iou_of_degenerate_boxes_is_zero_not_nan():
    z = np.array([[1.0, 1.0, 1.0, 1.0]])
    assert box_iou(z, z)[0] == 0.0


def test_success_curve_and_auc():
    # IoUs 1, 0.5, 1/3, 0 on four visible frames. IoU > t: t=0 -> 3 of 4; t in (0, 1/3) -> 3 (0.05..0.30:
    # 6 thresholds); t in [1/3, 0.5) -> 2 (0.35..0.45: 3); t in [0.5, 1) -> 1 (0.5..0.95: 10); t=1 -> 0.
    r = rec([T, T, T, T], [T, HALF, SHIFT, None])
    curve = success_curve(r)
    assert (curve[0], curve[1], curve[7], curve[10]) == (0.75, 0.75, 0.5, 0.25)
    assert curve[-1] == 0.0
    want = (0.75 + 6 * 0.75 + 3 * 0.5 + 10 * 0.25 + 0.0) / 21
    assert success_auc(r) == pytest.approx(want)


def test_absent_frames_are_not_scored_by_otb_metrics():
    # an absent frame with a box changes neither the success curve nor the precision
    a = rec([T, T], [T, HALF])
    b = rec([T, None, T], [T, AWAY, HALF])
    assert success_auc(a) == success_auc(b)
    assert precision_at(a) == precision_at(b) == 1.0


def test_precision_at_20_px():
    # centre errors: 0, 2.5 (HALF), 5 (SHIFT), 127 (AWAY), missing -> 3 of 5 within 20 px; within 3 px: 2
    r = rec([T] * 5, [T, HALF, SHIFT, AWAY, None])
    assert precision_at(r) == pytest.approx(0.6)
    assert precision_at(r, px=3.0) == pytest.approx(0.4)


def test_vot_lt_prefers_the_threshold_that_drops_wrong_boxes():
    # frames: visible T/T (conf 0.9), visible HALF (0.8), absent with a box (0.3), visible AWAY (0.2).
    # tau 0.9: Pr 1, Re 1/3 -> F 0.5. tau 0.8: Pr 0.75, Re 1.5/3=0.5 -> F 0.6.
    # tau 0.3: Pr 1.5/3=0.5, Re 0.5 -> F 0.5. tau 0.2: Pr 1.5/4, Re 0.5 -> F 0.4286.
    r = rec([T, T, None, T], [T, HALF, AWAY, AWAY], [0.9, 0.8, 0.3, 0.2])
    lt = long_term([r])
    assert lt.threshold == 0.8
    assert (lt.precision, lt.recall) == pytest.approx((0.75, 0.5))
    assert lt.f == pytest.approx(0.6)


def test_vot_lt_without_confidences_is_one_point():
    # no scores: every box counts. Pr = (1 + 0.5 + 0) / 3 boxes, Re = 1.5 / 3 visible frames
    r = rec([T, T, None, T], [T, HALF, AWAY, None])
    lt = long_term([r])
    assert lt.threshold == np.inf
    assert (lt.precision, lt.recall) == pytest.approx((0.5, 0.5))


def test_vot_lt_averages_pr_and_re_over_sequences():
    # seq a: one frame, IoU 1 (conf 0.9). seq b: two visible frames, IoU 0.5 at conf 0.5 and no box.
    # tau 0.9: Pr mean over a only = 1, Re mean(1, 0) = 0.5 -> F 2/3.
    # tau 0.5: Pr mean(1, 0.5) = 0.75, Re mean(1, 0.25) = 0.625 -> F 0.6818. Max at 0.5.
    a = rec([T], [T], [0.9])
    b = rec([T, T], [HALF, None], [0.5, None])
    lt = long_term([a, b])
    assert lt.threshold == 0.5
    assert lt.f == pytest.approx(2 * 0.75 * 0.625 / 1.375)


def test_vot_lt_with_no_box_is_zero():
    lt = long_term([rec([T, T], [None, None])])
    assert (lt.f, lt.threshold) == (0.0, None)


def test_redetection_counts_frames_from_reappearance():
    # absent on 2-3, back on 4; IoU >= 0.5 first on 6 -> 2 frames. Second absence on 8, back on 9,
    # found at once -> 0. A third absence runs to the end: no reappearance, no entry.
    truth = [T, T, None, None, T, T, T, T, None, T, None]
    boxes = [T, T, None, AWAY, None, SHIFT, HALF, T, None, T, None]
    r = rec(truth, boxes, fps=10.0)
    assert redetection_frames(r) == [2, 0]
    assert summarise([r]).redetect_s == [pytest.approx(0.2), 0.0]


def test_redetection_not_found_before_the_next_absence():
    # back on 3 but never IoU >= 0.5 before the absence on 5 (found only after it, on 6: that is the
    # second reappearance, 0 frames)
    truth = [T, None, None, T, T, None, T]
    boxes = [T, None, None, SHIFT, AWAY, None, T]
    assert redetection_frames(rec(truth, boxes)) == [None, 0]


def test_false_adoptions_are_episodes_of_confident_wrong_boxes():
    # tau 0.5. Frames 1-2: confident boxes on an absent target (one episode of 2 frames). Frame 4: a
    # confident box away from the truth (a second episode). Frame 5: AWAY but under tau: not counted.
    # Frame 6: SHIFT (IoU 1/3 >= 0.1) is a loose box on the target, not an adoption.
    truth = [T, None, None, T, T, T, T]
    boxes = [T, AWAY, AWAY, T, AWAY, AWAY, SHIFT]
    conf = [0.9, 0.8, 0.7, 0.9, 0.6, 0.4, 0.9]
    a = false_adoptions(rec(truth, boxes, conf), 0.5)
    assert (a.episodes, a.frames) == (2, 3)
    assert false_adoptions(rec(truth, boxes, conf), None).episodes == 0


def test_a_tracker_that_is_always_wrong_adopts_at_its_lowest_confidence():
    r = rec([T, T, T], [AWAY, AWAY, AWAY], [0.9, 0.2, 0.5])
    s = summarise([r])
    assert (s.lt.f, s.lt.threshold) == (0.0, 0.2)
    assert (s.adoptions.episodes, s.adoptions.frames) == (1, 3)


def test_summary_of_a_perfect_tracker():
    truth = [T, None, T, T]
    s = summarise([rec(truth, truth, [0.9, None, 0.9, 0.9])])
    assert s.auc == pytest.approx(20 / 21)  # IoU 1 is not > the last threshold, 1.0
    assert (s.precision_20, s.lt.f, s.redetect_frames) == (1.0, 1.0, [0])
    assert (s.adoptions.episodes, s.frames) == (0, 4)


def test_lengths_must_match():
    with pytest.raises(ValueError, match="lengths differ"):
        SequenceRecord.from_frames([T], [T, T], [None])
