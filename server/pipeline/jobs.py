"""The slow path's jobs, run on the worker thread: acquire (encode the operator's queries), check (verify the
tracked box, re-centre a drifted tracker) and search (re-detection: quickfind first, then the detector).

Every found object comes with a tracker caught up through the session's frame buffer (worker.catch_up).
Every box is scored the same way, Detector.match_in_box against the target's (mask-pooled) memory: the
target at acquisition and at checks, the negatives around and away from it on the same frames
(server.pipeline.calibration), and a search's candidates, so the session's calibration compares like
with like. The thresholds come from the session's TrackPolicy (server.pipeline.policy).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.pipeline.calibration import SIGMA_FLOOR, negative_boxes, stands_out
from server.pipeline.geometry import GeoMatch
from server.pipeline.memory import unit_mean
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import QuickHit, appearance_crop, ncc_at, quick_find
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Frame, Mask, Template
from server.pipeline.worker import FrameBuffer, Job, Result, catch_up

log = logging.getLogger(__name__)

HARD_NEGATIVES = 2  # the hardest negatives of a frame offered to the distractor memory


def size_consistent(
    box: Box,
    size_refs: tuple[tuple[float, float], ...],
    ratio_max: float = TrackPolicy.size_ratio_max,
    max_area_px: float = float("inf"),
) -> bool:
    """Whether `box`'s area is within ratio_max (either way) of any reference (w, h) (True without one) and
    at most `max_area_px`."""
    area = max(box.x1 - box.x0, 1.0) * max(box.y1 - box.y0, 1.0)
    if area > max_area_px:
        return False
    if not size_refs:
        return True
    ratios = [area / (max(w, 1.0) * max(h, 1.0)) for w, h in size_refs]
    return any(1.0 / ratio_max <= r <= ratio_max for r in ratios)


def negatives(
    detector: Any, frame: Frame, box: Box, query: np.ndarray, hard_above: float = float("inf")
) -> tuple[np.ndarray, list[tuple[float, np.ndarray]]]:
    """The calibration's negatives of the target at `box`: similarities (N,) of calibration.negative_boxes
    to `query` (Detector.match_in_box, as the target is scored), and, of the HARD_NEGATIVES highest, those
    scoring at least `hard_above` (look-alikes) with their box descriptors."""
    boxes = negative_boxes(box, frame.width, frame.height, seed=frame.index)
    if not boxes:
        return np.zeros(0), []
    sims = np.array([detector.match_in_box(frame, query, b) for b in boxes], np.float64)
    hardest = [i for i in np.argsort(sims)[::-1][:HARD_NEGATIVES] if sims[i] >= hard_above]
    return sims, [(float(sims[i]), detector.describe_box(frame, boxes[i])) for i in hardest]


def run_job(
    job: Job,
    detector: Any,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
    policy: TrackPolicy | None = None,
) -> Result:
    """Run one job with the detector; trackers for found objects are caught up through `frames`.

    Args:
        job: the job.
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region, describe_box,
            peak_elsewhere).
        frames: the fast path's frame buffer.
        new_tracker: makes an uninitialised BoxTracker.
        steps: catch-up steps per round (see catch_up).
        policy: the session's thresholds (TrackPolicy() when None).
    """
    try:
        return _run(job, detector, frames, new_tracker, steps, policy or TrackPolicy())
    except JobCancelledError:
        log.info("%s job of frame %d cancelled (a new query or a clear)", job.kind, job.frame.index)
        return Result(job.kind, job.generation, job.frame.index, 0.0)


class JobCancelledError(Exception):
    """The job's `cancelled` event was set: stop at this stage."""


def checkpoint(job: Job) -> None:
    """Raise JobCancelledError when the job was cancelled (called between model stages)."""
    if job.cancelled.is_set():
        raise JobCancelledError


def _run(
    job: Job,
    detector: Any,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
    policy: TrackPolicy,
) -> Result:
    checkpoint(job)
    if job.kind == "check":
        return _check(job, detector, frames, new_tracker, steps, policy)
    if job.kind == "acquire":
        return _acquire(job, detector, frames, new_tracker, steps)
    return _search(job, detector, frames, new_tracker, steps)


def _search(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """Re-detection: quickfind with the anchor first (no SAM), then, on a full pass, the detector.

    A candidate is taken when its size is plausible (size_consistent), its similarity reaches `job.accept`
    (the session's calibrated threshold) and it resembles no known look-alike more than the target.
    """
    assert job.query_vec is not None
    t0 = time.perf_counter()
    tried: list[str] = []
    geo = _geometric(job)
    if geo is not None and size_consistent(geo.box, job.size_refs, job.size_ratio_max):
        where = [round(v) for v in geo.box.as_list()]
        log.debug("search of frame %d: a template's keypoints place it at %s (%d inliers, confidence %.3f)",
                  job.frame.index, where, geo.inliers, geo.confidence)  # fmt: skip
        found = _found("search", job, geo.box, None, geo.confidence, frames, new_tracker, steps)
        found.evidence = "geometry"
        return found
    if job.appearance is not None:
        hit = quick_find(detector, job.frame, job.query_vec, job.appearance, job.accept, tried=tried)
        if hit is not None and _acceptable(job, detector, hit.box, hit.score, tried):
            log.debug(
                "search of frame %d: quick hit %.2f (ncc %.2f) at %s in %.0f ms", job.frame.index, hit.score,
                hit.ncc, [round(v) for v in hit.box.as_list()], (time.perf_counter() - t0) * 1e3,
            )  # fmt: skip
            return _found("search", job, hit.box, None, hit.score, frames, new_tracker, steps)
        if not job.full:
            ms, why = (time.perf_counter() - t0) * 1e3, "; ".join(tried) or "no DINO peak"
            log.debug("search of frame %d: no quick hit in %.0f ms (accept %.2f: %s)", job.frame.index, ms,
                      job.accept, why)  # fmt: skip
            return Result("search", job.generation, job.frame.index, 0.0)
    checkpoint(job)
    for d in detector.detect(job.frame, job.query_vec[None, :]):
        # The region's own (mask-pooled) similarity: a SAM mask's tight box, inset as a check's box is,
        # keeps only a small target's central patch or two (a 35 px robot scored 0.58 so, 0.78 by its mask).
        score = float(d.score)
        if score >= job.accept and _acceptable(job, detector, d.box, score, tried):
            log.debug("search of frame %d: found %.2f at %s in %.0f ms", job.frame.index, score,
                      [round(v) for v in d.box.as_list()], (time.perf_counter() - t0) * 1e3)  # fmt: skip
            return _found("search", job, d.box, d.mask, score, frames, new_tracker, steps)
        tried.append(f"region {[round(v) for v in d.box.as_list()]} {score:.2f}")
    log.debug("search of frame %d: nothing in %.0f ms (accept %.2f: %s)", job.frame.index,
              (time.perf_counter() - t0) * 1e3, job.accept, "; ".join(tried) or "no region")  # fmt: skip
    return Result("search", job.generation, job.frame.index, 0.0)


def _acceptable(job: Job, detector: Any, box: Box, score: float, tried: list[str]) -> bool:
    """Size and distractor tests of a search candidate whose similarity `score` reached job.accept."""
    where = [round(v) for v in box.as_list()]
    if not size_consistent(box, job.size_refs, job.size_ratio_max, job.max_area_px):
        tried.append(f"{where} {score:.2f} refused: size")
        return False
    if job.stand_out is not None and job.query_vec is not None:  # scored like its negatives and checks
        negs, _ = negatives(detector, job.frame, box, job.query_vec)
        own = float(detector.match_in_box(job.frame, job.query_vec, box))
        if not stands_out(own, negs, job.stand_out):
            tried.append(f"{where} {score:.2f} refused: does not stand out of its frame")
            return False
    if job.calibration is not None and job.box_query is not None and len(job.calibration.distractors):
        desc = detector.describe_box(job.frame, box)
        if job.calibration.resembles_distractor(desc, float(desc @ job.box_query)):
            tried.append(f"{where} {score:.2f} refused: resembles a known look-alike")
            return False
    return True


def _geometric(job: Job, templates: tuple[Any, ...] | None = None) -> GeoMatch | None:
    """The first template placement on the job's frame that the matcher accepts, else None."""
    if job.geometry is None:
        return None
    for feats in job.templates if templates is None else templates:
        hit = job.geometry.match(feats, job.frame.image)
        if job.geometry.accepted(hit):
            return hit
    return None


def _found(
    kind: str,
    job: Job,
    box: Box,
    mask: Mask | None,
    score: float,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
) -> Result:
    """A result for an object found at `box` on the job's frame, with a tracker caught up from there."""
    tracker, done = catch_up(new_tracker(), job.frame, box, frames, steps, job.cancelled)
    return Result(
        kind, job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score, tracker=tracker,
        tracked_to=done, gap=tracker is None,
    )  # fmt: skip


def _template_features(job: Job, encodings: list[Any]) -> tuple[Any, ...]:
    """The keypoints of the job's template queries (on their object masks), () without a matcher."""
    if job.geometry is None:
        return ()
    return tuple(
        job.geometry.features(q.image, getattr(e, "object_mask", None))
        for q, e in zip(job.queries, encodings, strict=True)
        if isinstance(q, Template)
    )


def _acquire(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """Encode the queries on the job's frame; the first click/box gives the region, else detection.

    Besides the descriptors, the result carries the calibration's first samples on this frame: the found
    box's own similarity to the memory it starts (`box_score`) and the negatives around and away from it.
    A template's best region is the answer only when it is plausible in size (job.max_area_px).
    """
    encodings = []
    for q in job.queries:
        encodings.append(detector.encode(job.frame, q))
        checkpoint(job)
    templates = _template_features(job, encodings)
    checkpoint(job)
    located = [(i, e) for i, e in enumerate(encodings) if e.box is not None]
    geo = None if located else _geometric(job, templates)
    evidence = "operator" if located else "appearance"
    if located:
        chosen, enc = located[0]
        box, mask, score, original, region = enc.box, enc.mask, 1.0, enc.descriptor, None
    elif geo is not None:  # a template's keypoints placed it: a probability, whatever DINO says
        chosen, box, mask, score, evidence = 0, geo.box, None, geo.confidence, "geometry"
        original, region = encodings[0].descriptor, detector.describe_region(job.frame, geo.box).descriptor
    else:
        # every query row (a template has one per scale) with the encoding it came from
        rows = [(i, q) for i, e in enumerate(encodings) for q in e.queries()]
        checkpoint(job)
        detected = detector.detect(job.frame, np.stack([q for _, q in rows]))
        found = [d for d in detected if size_consistent(d.box, (), max_area_px=job.max_area_px)]
        log.debug("acquisition of frame %d: %s", job.frame.index, "; ".join(
            f"{d.score:.2f} at {[round(v) for v in d.box.as_list()]}{'' if d in found else ' (too large)'}"
            for d in detected) or "no region above the detector's threshold")  # fmt: skip
        if not found:  # nothing in view yet: the descriptors let the session search the next frames
            extras = [e.descriptor for e in encodings[1:]]
            return Result("acquire", job.generation, job.frame.index, 0.0, original=encodings[0].descriptor,
                          extras=extras, templates=templates)  # fmt: skip
        best = found[0]
        (chosen, original), box, mask, score = rows[best.query_index], best.box, best.mask, best.score
        region = detector.describe_region(job.frame, best.box).descriptor
    extras = [e.descriptor for i, e in enumerate(encodings) if i != chosen]
    if job.box is not None:  # a box query tracked from its own frame: that box is the target
        box = job.box.clipped(job.frame.width, job.frame.height)
    box_desc = detector.describe_box(job.frame, box)  # the frame's DINO features are cached by now
    # A picture's best DINO region is a guess: scored with its own descriptor in the query it matches
    # itself (a grass patch at 0.59 "stood out" so and then held the lock); only what the operator gave
    # or keypoints placed may describe the target here.
    learnt = region if evidence != "appearance" else None
    query = unit_mean([d for d in (original, *extras, learnt) if d is not None])
    own = float(detector.match_in_box(job.frame, query, box))
    negs, hard = negatives(detector, job.frame, box, query, own - 2 * SIGMA_FLOOR)
    tracker, done = (
        catch_up(new_tracker(), job.frame, box, frames, steps, job.cancelled)
        if job.catch_up
        else (None, job.frame.index)
    )
    return Result(
        "acquire", job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score,
        descriptor=region, box_descriptor=box_desc, original=original, extras=extras, tracker=tracker,
        tracked_to=done, gap=tracker is None and job.catch_up, negatives=negs, hard=hard,
        box_score=own, evidence=evidence, templates=templates,
    )  # fmt: skip


def _appearance_drift(job: Job, detector: Any, own: float, policy: TrackPolicy) -> QuickHit | None:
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
    job: Job, detector: Any, own: float, score: float, policy: TrackPolicy
) -> QuickHit | None:
    """Where the anchor sits at a DINO peak away from the tracked box, when it fits there clearly better
    than in the box (anchor correlation `own`, DINO match `score`), by policy.drift_margin on both; else None.

    The same test as a detection elsewhere, without SAM: a check that re-centred only through the detector
    took 5 s live (one thread beside tar-sim and the page), while the drone followed the slid box.
    """
    assert job.appearance is not None
    assert job.query_vec is not None
    tried: list[str] = []
    accept = max(job.accept, score + policy.drift_margin)
    min_ncc = max(policy.drift_hit_ncc, own + policy.drift_margin)
    hit = quick_find(detector, job.frame, job.query_vec, job.appearance, accept, min_ncc=min_ncc,
                     tried=tried, away_from=job.box)  # fmt: skip
    if hit is not None and _acceptable(job, detector, hit.box, hit.score, tried):
        where = [round(v) for v in hit.box.as_list()]
        log.debug("check of frame %d: the anchor is at %s (ncc %.2f vs %.2f, match %.2f vs %.2f)",
                  job.frame.index, where, hit.ncc, own, hit.score, score)  # fmt: skip
        return hit
    log.debug("check of frame %d: no quick re-centring (%s)", job.frame.index, "; ".join(tried) or "no peak")
    return None


def _recentre(
    result: Result,
    box: Box,
    mask: Mask | None,
    score: float,
    job: Job,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
) -> Result:
    """A check's result moved to `box` on the job's frame, with a tracker caught up from there (the tracked
    box's own similarity stays in `box_score`: the check is judged on it if the move cannot be adopted)."""
    result.box_score = result.score
    result.box, result.mask, result.score = box, mask, score
    result.tracker, result.tracked_to = catch_up(new_tracker(), job.frame, box, frames, steps, job.cancelled)
    result.gap = result.tracker is None
    return result


def _check(
    job: Job,
    detector: Any,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
    policy: TrackPolicy,
) -> Result:
    """DINO-describe the tracked box (no SAM); look for the object elsewhere when the similarity map says so.

    The check costs one DINO pass. With `job.drift` (auto level), when the similarity map to it peaks
    away from the tracked box (Detector.peak_elsewhere), a detection runs on the same frame; when its best
    detection (similarity >= job.accept) lies elsewhere than the tracked box (IoU < 0.5) and matches
    clearly better than the tracked box does (by policy.drift_margin), the result carries it with a
    caught-up tracker: the tracker drifted (onto the ground beside a small target, typically) and the session
    re-centres it there. Without the margin a look-alike patch of ground (0.90-0.93 against a 40 px cup
    that itself scores 0.85-0.93) pulled a tracker that was on the target away from it.

    With the anchor appearance (`job.appearance`) the grey look decides as well: a box that no longer
    correlates with it moves to where quickfind places it (`_appearance_drift`), and a DINO detection
    elsewhere is taken only when it correlates with the anchor better than the tracked box does.
    """
    assert job.box is not None
    desc = detector.describe_box(job.frame, job.box)
    result = Result("check", job.generation, job.frame.index, 0.0, descriptor=desc)
    result.crop = appearance_crop(job.frame.image, job.box)
    if job.query_vec is None:
        return result
    result.score = detector.match_in_box(job.frame, job.query_vec, job.box)
    result.negatives, result.hard = negatives(detector, job.frame, job.box, job.query_vec, job.hard_above)
    if not job.drift:
        return result
    anchor = job.appearance
    own = ncc_at(job.frame.image, job.box, anchor) if anchor is not None else -1.0
    hit = _appearance_drift(job, detector, own, policy) if anchor is not None else None
    if hit is not None:
        return _recentre(result, hit.box, None, hit.score, job, frames, new_tracker, steps)
    if not detector.peak_elsewhere(job.frame, job.query_vec, job.box):
        return result
    quick = _quick_elsewhere(job, detector, own, result.score, policy) if anchor is not None else None
    if quick is not None:
        return _recentre(result, quick.box, None, quick.score, job, frames, new_tracker, steps)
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
        if not _acceptable(job, detector, best.box, best.score, tried):  # what a search would refuse
            log.debug("check of frame %d: no re-centring: %s", job.frame.index, "; ".join(tried))
            return result
        return _recentre(result, best.box, best.mask, best.score, job, frames, new_tracker, steps)
    return result
