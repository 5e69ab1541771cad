"""The check job (run where the jobs run: server.pipeline.jobs): verify the tracked box with one DINO pass
and, when the tracker drifted off the target, re-centre it where the target is (the result asks for a
tracker there: Result.follow).

A drifted box is found two ways, cheapest first: its grey appearance no longer correlates with the target's
anchor (its first verified view), or the DINO similarity map peaks away from it while the box itself fails
the check (a box that the target's calibrated model still holds to be the target stays where it is: a peak
elsewhere is then a look-alike, which outscores the target whenever the target turns). Either way the
anchor is placed at the map's peaks first (server.pipeline.quickfind, no SAM); only when that finds nothing
does the detector (SAM) look. A move is taken only as a search would take the candidate
(server.pipeline.candidates.acceptable) and only when it matches clearly better than the tracked box
(TrackPolicy.drift_margin).

Pixels: XYXY, x right, y down, on the job's frame.
"""

from __future__ import annotations

import logging

import numpy as np

from server.pipeline.calibration import stands_out
from server.pipeline.candidates import acceptable, look_scores, negatives
from server.pipeline.detector_like import DetectorLike
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import QuickHit, appearance_crop, ncc_at, quick_find
from server.pipeline.track import iou
from server.pipeline.types import Box, Mask
from server.pipeline.worker import Job, Result, checkpoint

log = logging.getLogger(__name__)

REFIT_IOU = 0.5  # a refit's box overlapping the tracked box this much is the same object (the usual match)


def _appearance_drift(job: Job, detector: DetectorLike, own: float, policy: TrackPolicy) -> QuickHit | None:
    """Where quickfind places the anchor clearly away from the tracked box, when that box (anchor
    correlation `own`) lost the target's look; None when it did not, or the anchor is nowhere better.

    The DINO score of a box cannot tell a small target from look-alike ground (a 40 px cup and dark
    patches of grass both score 0.85-0.93), but its grey appearance can: on simulator sequences the cup's
    anchor correlates 0.92 (median) with the cup and at most 0.59 with grass.
    """
    assert job.appearance is not None
    assert job.box is not None
    assert job.query_vec is not None
    if own >= policy.drift_own_ncc:
        return None
    hit = quick_find(
        detector, job.frame, job.query_vec, job.appearance, job.accept, min_ncc=policy.drift_hit_ncc,
        away_from=job.box,
    )  # fmt: skip
    if hit is None:
        log.debug("check of frame %d: box ncc %.2f, no better place for the appearance", job.frame.index, own)
        return None
    log.debug("check of frame %d: box ncc %.2f, the appearance is at %s (ncc %.2f, match %.2f)",
              job.frame.index, own, [round(v) for v in hit.box.as_list()], hit.ncc, hit.score)  # fmt: skip
    return hit


def _quick_elsewhere(
    job: Job, detector: DetectorLike, own: float, score: float, policy: TrackPolicy
) -> QuickHit | None:
    """Where the anchor sits at a DINO peak away from the tracked box, when it fits there clearly better
    than in the box (anchor correlation `own`, DINO match `score`), by policy.drift_margin on both; else None.

    The same test as a detection elsewhere, without SAM, so that a drifted box is left within one DINO pass
    rather than after a SAM embedding (docs/tracking.md).
    """
    assert job.appearance is not None
    assert job.query_vec is not None
    tried: list[str] = []
    accept = max(job.accept, score + policy.drift_margin)
    min_ncc = max(policy.drift_hit_ncc, own + policy.drift_margin)
    hit = quick_find(detector, job.frame, job.query_vec, job.appearance, accept, min_ncc=min_ncc,
                     tried=tried, away_from=job.box)  # fmt: skip
    if hit is not None and acceptable(job, detector, hit.box, hit.score, tried):
        where = [round(v) for v in hit.box.as_list()]
        log.debug("check of frame %d: the anchor is at %s (ncc %.2f vs %.2f, match %.2f vs %.2f)",
                  job.frame.index, where, hit.ncc, own, hit.score, score)  # fmt: skip
        return hit
    log.debug("check of frame %d: no quick re-centring (%s)", job.frame.index, "; ".join(tried) or "no peak")
    return None


def _passes(job: Job, result: Result, policy: TrackPolicy) -> float | None:
    """The check's confidence (TrackPolicy.check_confidence) when the tracked box passes it by the target's
    calibrated model, as the session will judge it (TrackPolicy.check_passes); None when it fails, and
    without a calibration (a job built outside a session: the box is not judged)."""
    if job.calibration is None or result.score is None:
        return None
    negs = result.negatives if result.negatives is not None else np.zeros(0)
    conf = policy.check_confidence(job.calibration, result.score, negs, job.prior, result.look_scores)
    return conf if policy.check_passes(conf, result.score) else None


def _box_holds(job: Job, result: Result, policy: TrackPolicy) -> bool:
    """Whether the tracked box passes this check (`_passes`): then a peak elsewhere is a look-alike, not a
    sign of drift, and the tracker stays."""
    conf = _passes(job, result, policy)
    if conf is None:
        return False
    log.debug("check of frame %d: the map peaks elsewhere, but the box holds the target (similarity %.2f, "
              "confidence %.2f): kept", job.frame.index, result.score, conf)  # fmt: skip
    return True


def _refit(job: Job, detector: DetectorLike, result: Result, policy: TrackPolicy) -> Result:
    """`result` with the tracked box refitted to SAM's mask of the object in it (TrackPolicy.refit_box) when
    that mask's box is the same object (IoU >= REFIT_IOU with the tracked box) and holds the target as
    surely as a re-detection must (confidence >= policy.accept_confidence); else `result` as it
    is. The tracker's scale drifts between checks; the mask's box is the object's extent on the job's
    frame. (Not "matches at least as well as the tracked box": a box's match pools its inset interior, so
    a tighter box scores a little higher, and every refit that grew a shrunk box was refused by 0.00-0.01.)
    """
    assert job.box is not None
    assert job.query_vec is not None
    assert result.score is not None
    checkpoint(job)
    mask = detector.segment_box(job.frame, job.box)
    fit = mask.box() if mask is not None else None
    if fit is None or iou(fit, job.box) < REFIT_IOU:
        return result
    cal = job.calibration
    assert cal is not None  # _passes judged the box with it
    score = float(detector.match_in_box(job.frame, job.query_vec, fit))
    negs = result.negatives if result.negatives is not None else np.zeros(0)
    # before any verified view, as a re-detection then must: standing out of its frame at accept_confidence
    sure = cal.confidence(score) >= policy.accept_confidence if cal.n_pos else stands_out(
        score, negs, policy.accept_confidence
    )  # fmt: skip
    if not sure:
        log.debug("check of frame %d: refit %s matches %.2f, not as surely the target as a re-detection: "
                  "kept", job.frame.index, [round(v) for v in fit.as_list()], score)  # fmt: skip
        return result
    result = _recentre(result, fit, mask, score)
    result.refit = True
    return result


def _recentre(result: Result, box: Box, mask: Mask | None, score: float) -> Result:
    """A check's result moved to `box` on the job's frame, to be tracked from there (the tracked box's own
    similarity stays in `box_score`: the check is judged on it if the move cannot be adopted)."""
    result.box_score = result.score
    result.box, result.mask, result.score, result.follow = box, mask, score, True
    return result


def run_check(job: Job, detector: DetectorLike, policy: TrackPolicy) -> Result:
    """The check (`_check`); then, with policy.refit_box, a box that passes it and was not moved is refitted
    to its object's mask (`_refit`)."""
    result = _check(job, detector, policy)
    if policy.refit_box and not result.follow and _passes(job, result, policy) is not None:
        return _refit(job, detector, result, policy)
    return result


def _check(job: Job, detector: DetectorLike, policy: TrackPolicy) -> Result:
    """DINO-describe the tracked box (no SAM); look for the object elsewhere when the similarity map says so.

    The check costs one DINO pass. With `job.drift` (auto level), when the similarity map to it peaks
    away from the tracked box (Detector.peak_elsewhere), a detection runs on the same frame; when its best
    detection (similarity >= job.accept) lies elsewhere than the tracked box (IoU < 0.5) and matches
    clearly better than the tracked box does (by policy.drift_margin), the result carries it with a
    caught-up tracker: the tracker drifted (onto the ground beside a small target, typically) and the session
    re-centres it there. Without the margin a look-alike patch of ground (0.90-0.93 against a 40 px cup
    that itself scores 0.85-0.93) pulled a tracker that was on the target away from it.

    A map that peaks elsewhere moves nothing while the tracked box passes the check (`_box_holds`).
    With the anchor appearance (`job.appearance`) the grey look decides as well: a box that no longer
    correlates with it moves to where quickfind places it (`_appearance_drift`); where the map peaks
    elsewhere, the anchor is placed at those peaks before any detection (`_quick_elsewhere`, no SAM); and a
    DINO detection elsewhere is taken only when it correlates with the anchor better than the tracked box.
    """
    assert job.box is not None
    desc = detector.describe_box(job.frame, job.box)
    result = Result("check", job.generation, job.frame.index, 0.0, descriptor=desc)
    result.crop = appearance_crop(job.frame.image, job.box)
    if job.query_vec is None:
        return result
    result.score = detector.match_in_box(job.frame, job.query_vec, job.box)
    result.negatives, result.hard = negatives(detector, job.frame, job.box, job.query_vec, job.hard_above)
    if job.stand_out is not None:  # no positives yet: the box must stand out, on the template's look too
        result.look_scores = look_scores(job.frame, job.box, job.look)
    if not job.drift:
        return result
    anchor = job.appearance
    own = ncc_at(job.frame.image, job.box, anchor) if anchor is not None else -1.0
    hit = _appearance_drift(job, detector, own, policy) if anchor is not None else None
    if hit is not None:
        return _recentre(result, hit.box, None, hit.score)
    if not detector.peak_elsewhere(job.frame, job.query_vec, job.box):
        return result
    if _box_holds(job, result, policy):
        return result
    quick = _quick_elsewhere(job, detector, own, result.score, policy) if anchor is not None else None
    if quick is not None:
        return _recentre(result, quick.box, None, quick.score)
    checkpoint(job)
    found = [d for d in detector.detect(job.frame, job.query_vec[None, :]) if d.score >= job.accept]
    if found and iou(found[0].box, job.box) < 0.5 and found[0].score >= result.score + policy.drift_margin:
        best = found[0]
        theirs = ncc_at(job.frame.image, best.box, anchor) if anchor is not None else None
        log.debug("check of frame %d: detection elsewhere %.2f vs %.2f in the box, anchor ncc %s vs %.2f",
                  job.frame.index, best.score, result.score, theirs, own)  # fmt: skip
        if theirs is not None and theirs < own + policy.drift_margin:
            return result  # it does not look more like the target than the tracked box
        tried: list[str] = []
        if not acceptable(job, detector, best.box, best.score, tried):  # what a search would refuse
            log.debug("check of frame %d: no re-centring: %s", job.frame.index, "; ".join(tried))
            return result
        return _recentre(result, best.box, best.mask, best.score)
    return result
