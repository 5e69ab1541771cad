"""The per-target score model, the negatives and the distractor memory; the state table and the policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.pipeline.calibration import ScoreModel, negative_boxes, search_prior, stands_out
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
        (float("nan"), [0.3, 0.35], False),  # no score
        (float("nan"), [], False),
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
    target, so a candidate must reach accept_confidence in the model of that one view against the
    negatives (mean 0.2, their own spread): above the midpoint 0.575 by logit(0.9) sigma^2 / gap."""
    policy = TrackPolicy()
    cal = _model([], [0.15, 0.2, 0.25]).snapshot()
    assert cal.n_pos == 0
    assert cal.mu_neg == pytest.approx(0.2)
    assert policy.unverified_accept(cal, None) == pytest.approx(policy.accept_similarity(cal))
    sigma = float(np.std([0.15, 0.2, 0.25]))
    want = 0.575 + math.log(0.9 / 0.1) * sigma**2 / (0.95 - 0.2)
    assert policy.unverified_accept(cal, 0.95) == pytest.approx(want)
    assert policy.unverified_accept(cal, 0.95, search_prior(45 * 45, 640 * 480)) > want + 0.01
    verified = _model([0.7], [0.15, 0.2, 0.25]).snapshot()  # a check passed: the calibration decides
    assert policy.unverified_accept(verified, 0.95) == pytest.approx(policy.accept_similarity(verified))


def test_a_search_prior_counts_the_places_a_target_sized_box_can_take() -> None:
    assert search_prior(40 * 40, 640 * 480) == pytest.approx(1600 / (640 * 480))
    assert search_prior(400 * 400, 640 * 480) == 0.5  # a target over half the frame: at most even odds
    assert search_prior(0.0, 640 * 480) == pytest.approx(1 / (640 * 480))


def test_a_searchs_pick_needs_the_log_prior_odds_more_evidence_for_the_same_probability() -> None:
    cal = _model([0.7, 0.8, 0.9], [0.2, 0.3, 0.4, 0.5]).snapshot()
    prior = search_prior(45 * 45, 640 * 480)
    for s in (0.5, 0.55, 0.6):
        shifted = math.log(cal.confidence(s, prior) / (1 - cal.confidence(s, prior)))
        even = math.log(cal.confidence(s) / (1 - cal.confidence(s)))
        assert shifted == pytest.approx(even + math.log(prior / (1 - prior)))
    at = cal.similarity_at(0.9, prior)
    assert at > cal.similarity_at(0.9)
    assert cal.confidence(at, prior) == pytest.approx(0.9)
    negatives = np.array([0.2, 0.3, 0.25, 0.35, 0.28])
    assert stands_out(0.45, negatives, 0.9)
    assert not stands_out(0.45, negatives, 0.9, prior)


def test_negatives_alone_keep_their_own_spread() -> None:
    m = ScoreModel()
    m.add_negatives(np.array([0.1, 0.3, 0.5]))
    assert m.snapshot().sigma == pytest.approx(np.std([0.1, 0.3, 0.5]))


def test_a_patch_of_grass_adopted_as_the_target_in_tar_sims_turtle_fast_is_refused_at_its_prior() -> None:
    """The numbers of a turtle_fast run (gcs.log): the operator's box scored itself 0.95 against negatives
    0.28 +- 0.09 and hid; a search adopted grass at 0.63 (the even-odds midpoint asked 0.615) and the drone
    followed it for 30 s. Later, with two verified views (0.71, 0.77; negatives 0.24 +- 0.10), a search's
    grass pick checked at 0.56 passed with confidence 0.98. At a search's prior both are refused; the
    target's own re-views of that run (0.74-0.92) still pass."""
    policy, prior = TrackPolicy(), search_prior(45 * 45, 640 * 480)
    rng = np.random.default_rng(0)
    hidden = ScoreModel()
    hidden.add_negatives(0.28 + 0.09 * rng.standard_normal(64))
    cal = hidden.snapshot()
    assert 0.5 * (0.95 + cal.mu_neg) < 0.63  # the old rule's accept
    assert policy.unverified_accept(cal, 0.95, prior) > 0.63
    assert policy.unverified_accept(cal, 0.95, prior) < 0.74
    seen = ScoreModel()
    for p in (0.709, 0.774):
        seen.add_positive(p)
    seen.add_negatives(0.24 + 0.10 * rng.standard_normal(128))
    cal = seen.snapshot()
    assert policy.check_passes(policy.check_confidence(cal, 0.559, np.zeros(0)), 0.559)  # equal priors
    assert not policy.check_passes(policy.check_confidence(cal, 0.559, np.zeros(0), prior), 0.559)
    for s in (0.74, 0.85, 0.92):
        assert policy.check_passes(policy.check_confidence(cal, s, np.zeros(0), prior), s)


def test_a_model_that_knows_nothing_says_one_half_whatever_the_prior() -> None:
    """No positives yet (a search's pick accepted by standing out of its frame): its score is "unknown"
    (0.5), not the search prior of one place among hundreds."""
    m = ScoreModel()
    m.add_negatives(np.array([0.2, 0.3]))
    assert m.snapshot().confidence(0.8, search_prior(45 * 45, 640 * 480)) == 0.5


# A turtle template's DINO match at its background's level (paper suite, turtle_fan_dino_o): the region
# scores 0.57 among grass boxes up to 0.59; its template picture's look correlates 0.70 with it and
# 0.30-0.45 with the grass boxes (measured on rendered frames, docs/tracking.md).
DINO_NEGS = np.array([0.45, 0.48, 0.50, 0.52, 0.55, 0.59, 0.47, 0.50])
LOOK_NEGS = np.array([0.30, 0.35, 0.40, 0.38, 0.42, 0.45, 0.33, 0.36])
PRIOR = 1 / 340  # one place of ~340 of its size


def test_a_second_cue_adds_its_evidence_and_the_region_must_beat_every_box_on_the_sum() -> None:
    assert not stands_out(0.57, DINO_NEGS, 0.5, PRIOR)  # under a negative by DINO alone
    assert stands_out(0.57, DINO_NEGS, 0.5, PRIOR, (0.70, LOOK_NEGS))
    assert not stands_out(0.57, DINO_NEGS, 0.5, PRIOR, (0.44, LOOK_NEGS))  # looks like the grass
    # the best DINO negative with the best look among them: the region no longer beats it on the sum
    rival = LOOK_NEGS.copy()
    rival[5] = 0.72
    assert not stands_out(0.57, DINO_NEGS, 0.5, PRIOR, (0.70, rival))


def test_a_second_cue_without_its_own_scores_changes_nothing() -> None:
    for sim in (0.57, 0.70):
        alone = stands_out(sim, DINO_NEGS, 0.5, PRIOR)
        assert stands_out(sim, DINO_NEGS, 0.5, PRIOR, (float("nan"), LOOK_NEGS)) is alone
        assert stands_out(sim, DINO_NEGS, 0.5, PRIOR, (0.9, np.full(8, np.nan))) is alone
        assert stands_out(sim, DINO_NEGS, 0.5, PRIOR, (0.9, LOOK_NEGS[:3])) is alone  # not the same boxes
    partly = LOOK_NEGS.copy()
    partly[[0, 5]] = np.nan  # boxes at the frame's edge: not scored there, the others still are
    assert stands_out(0.57, DINO_NEGS, 0.5, PRIOR, (0.70, partly))
