"""The per-target score model, the negatives and the distractor memory; the state table and the policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.pipeline.calibration import ScoreModel, negative_boxes, stands_out
from server.pipeline.policy import RESTART, TRANSITIONS, Phase, TrackPolicy, allowed, public
from server.pipeline.track import iou
from server.pipeline.types import Box, TrackStatus


def _model(pos: list[float], neg: list[float]) -> ScoreModel:
    m = ScoreModel()
    for p in pos:
        m.add_positive(p)
    m.add_negatives(np.array(neg))
    return m


def test_confidence_is_half_way_between_the_means_and_rises_with_similarity() -> None:
    cal = _model([0.85, 0.9, 0.88], [0.3, 0.35, 0.4, 0.32]).snapshot()
    mid = 0.5 * (cal.mu_pos + cal.mu_neg)
    assert cal.confidence(mid) == pytest.approx(0.5)
    values = [cal.confidence(s) for s in np.linspace(0.0, 1.0, 21)]
    assert values == sorted(values)
    assert cal.confidence(0.88) > 0.99
    assert cal.confidence(0.33) < 0.01


def test_the_same_similarity_means_different_things_on_different_backgrounds() -> None:
    plain_wall = _model([0.9, 0.92], [0.2, 0.25, 0.3]).snapshot()
    look_alike_grass = _model([0.72, 0.75], [0.6, 0.66, 0.7]).snapshot()
    assert plain_wall.confidence(0.68) > 0.9  # far above the wall
    assert look_alike_grass.confidence(0.68) < 0.5  # among the grass


def test_a_target_that_does_not_stand_out_gives_no_information() -> None:
    cal = _model([0.4], [0.5, 0.6]).snapshot()
    assert not cal.separable()
    assert cal.confidence(0.9) == 0.5
    assert ScoreModel().snapshot().confidence(0.9) == 0.5
    assert math.isinf(ScoreModel().snapshot().sigma) is False


def test_best_negative_is_the_highest_of_the_recent_frames() -> None:
    m = _model([0.9], [0.1, 0.2])
    m.add_negatives(np.array([0.55, 0.3]))
    assert m.snapshot().best_negative == pytest.approx(0.55)
    for _ in range(10):  # older frames leave the window
        m.add_negatives(np.array([0.2]))
    assert m.snapshot().best_negative == pytest.approx(0.2)


def test_a_candidate_closer_to_a_known_look_alike_than_to_the_target_is_refused() -> None:
    eye = np.eye(384, dtype=np.float32)
    m = _model([0.9], [0.1])
    grass = eye[1]
    m.add_distractor(grass, 0.7)
    cal = m.snapshot()
    near_grass = (0.8 * eye[1] + 0.6 * eye[0]).astype(np.float32)  # cos 0.8 to grass, 0.6 to the target
    assert cal.resembles_distractor(near_grass, 0.6)
    near_target = (0.6 * eye[1] + 0.8 * eye[0]).astype(np.float32)
    assert not cal.resembles_distractor(near_target, 0.8)
    assert not ScoreModel().snapshot().resembles_distractor(near_grass, 0.6)


@pytest.mark.parametrize(
    ("similarity", "negatives", "ok"),
    [
        (0.9, [0.3, 0.35, 0.4, 0.3], True),  # far above its surround
        (0.58, [0.3, 0.55, 0.5, 0.45], False),  # barely above the best negative: not with 0.9 confidence
        (0.5, [0.3, 0.55], False),  # under a negative
        (0.5, [], True),  # nothing to compare with
    ],
)
def test_a_region_must_stand_out_of_its_own_frame(
    similarity: float, negatives: list[float], ok: bool
) -> None:
    assert stands_out(similarity, np.array(negatives), 0.9) is ok


def test_negative_boxes_have_the_targets_size_and_never_overlap_it() -> None:
    box = Box(200, 150, 260, 200)
    boxes = negative_boxes(box, 640, 480, seed=3)
    assert len(boxes) == 16
    assert all(iou(b, box) == 0.0 for b in boxes)
    assert all(b.x0 >= 0 and b.x1 <= 640 and b.y0 >= 0 and b.y1 <= 480 for b in boxes)
    full = [b for b in boxes if abs((b.x1 - b.x0) - 60) < 1e-6 and abs((b.y1 - b.y0) - 50) < 1e-6]
    assert len(full) >= 12
    assert negative_boxes(box, 640, 480, seed=3) == boxes  # repeatable
    corner = negative_boxes(Box(0, 0, 60, 50), 640, 480, seed=1)
    assert all(b.area >= 0.5 * 60 * 50 for b in corner)  # at least half inside the frame


def test_every_phase_has_a_public_state_and_the_table_is_closed() -> None:
    for phase in Phase:
        assert isinstance(public(phase), TrackStatus)
        assert phase in TRANSITIONS
        for dst in TRANSITIONS[phase]:
            assert dst in Phase
    assert public(Phase.CONFIRMING) == TrackStatus.TRACKING
    assert public(Phase.SEARCHING) == TrackStatus.REDETECTING
    assert public(Phase.ACQUIRE_SEARCH) == TrackStatus.ACQUIRING
    assert not allowed(Phase.SEARCHING, Phase.TRACKING)  # a re-detection is verified first
    assert not allowed(Phase.ACQUIRE_SEARCH, Phase.TRACKING)
    assert all(allowed(p, r) for p in Phase for r in RESTART)


def test_policy_refuses_values_that_are_not_probabilities() -> None:
    with pytest.raises(ValueError, match="probability"):
        TrackPolicy(accept_confidence=1.5)
    with pytest.raises(ValueError, match="hard_loss"):
        TrackPolicy(hard_loss_confidence=0.6, loss_confidence=0.5)

    class Vision:
        tau_frames = 7
        loss_confidence = 0.4
        unrelated = "x"

    p = TrackPolicy.from_settings(Vision())
    assert (p.tau_frames, p.loss_confidence, p.loss_checks) == (7, 0.4, TrackPolicy().loss_checks)


def test_before_a_verified_view_a_redetection_must_resemble_the_operators_region_more_than_ground() -> None:
    """No positives yet: the operator's region (own similarity 0.95 on its frame) is the only view of the
    target, so a candidate must lie above the midpoint of it and the negatives' mean (0.2): 0.575."""
    policy = TrackPolicy()
    cal = _model([], [0.15, 0.2, 0.25]).snapshot()
    assert cal.n_pos == 0
    assert cal.mu_neg == pytest.approx(0.2)
    assert policy.unverified_accept(cal, None) == pytest.approx(policy.accept_similarity(cal))
    assert policy.unverified_accept(cal, 0.95) == pytest.approx(0.575)
    verified = _model([0.7], [0.15, 0.2, 0.25]).snapshot()  # a check passed: the calibration decides
    assert policy.unverified_accept(verified, 0.95) == pytest.approx(policy.accept_similarity(verified))
