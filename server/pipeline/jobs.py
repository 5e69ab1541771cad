"""The slow path's jobs, run in the model process (or on the worker thread): acquire (encode the operator's
queries), check (verify the tracked box, re-centre a drifted tracker: server.pipeline.check) and search
(re-detection: quickfind first, then the detector).

Every found object's result asks for a tracker (Result.follow): the session's worker starts it on the job's
frame and catches it up through its frame buffer (worker.caught_up), so that these jobs need only the
models and can run in a process of their own (server.pipeline.model_process).
Every box is scored the same way, Detector.match_in_box against the target's (mask-pooled) memory: the
target at acquisition and at checks, the negatives around and away from it on the same frames
(server.pipeline.calibration), and a search's candidates, so the session's calibration compares like
with like. The thresholds come from the session's TrackPolicy (server.pipeline.policy).
"""

from __future__ import annotations

import logging
import time
from functools import partial
from typing import Any

import numpy as np

from server.pipeline.calibration import SIGMA_FLOOR
from server.pipeline.candidates import acceptable, look_scores, negatives, size_consistent
from server.pipeline.check import run_check
from server.pipeline.detector_like import DetectorLike
from server.pipeline.encodings import QueryEncoding
from server.pipeline.geometry import GeoMatch
from server.pipeline.memory import unit_mean
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import appearance_crop, quick_find
from server.pipeline.text_query import TextNotFoundError
from server.pipeline.types import Box, Mask, Query, Template, Text
from server.pipeline.worker import Job, JobCancelledError, Result, checkpoint

log = logging.getLogger(__name__)


def run_job(job: Job, detector: DetectorLike, policy: TrackPolicy | None = None) -> Result:
    """Run one job with the detector (no tracker: a found box comes back with Result.follow set).

    Args:
        job: the job.
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region, describe_box,
            peak_elsewhere).
        policy: the session's thresholds (TrackPolicy() when None).
    """
    try:
        return _run(job, detector, policy or TrackPolicy())
    except JobCancelledError:
        log.info("%s job of frame %d cancelled (a new query or a clear)", job.kind, job.frame.index)
        return Result(job.kind, job.generation, job.frame.index, 0.0)


def _run(job: Job, detector: DetectorLike, policy: TrackPolicy) -> Result:
    checkpoint(job)
    if job.kind == "check":
        return run_check(job, detector, policy)
    result = _acquire(job, detector) if job.kind == "acquire" else _search(job, detector)
    _pace_geometry(job, detector)
    return result


def _pace_geometry(job: Job, detector: DetectorLike) -> None:
    """Tell the job's keypoint matcher what DINO's pass on a frame costs now: its SIFT budget follows it
    (GeometryMatcher.pace), so a busy machine, which slows both, does not turn SIFT off."""
    ms = getattr(detector, "last_timings_ms", {}).get("features")
    if job.geometry is not None and ms is not None:
        job.geometry.pace(ms)


def _search(job: Job, detector: DetectorLike) -> Result:
    """Re-detection: quickfind with the anchor first (no SAM), then, on a full pass, the detector.

    A candidate is taken when its size is plausible (size_consistent), its similarity reaches `job.accept`
    (the session's calibrated threshold) and it resembles no known look-alike more than the target.
    """
    assert job.query_vec is not None
    t0 = time.perf_counter()
    tried: list[str] = []
    geo = _geometric(job)
    if geo is not None and not size_consistent(geo.box, job.size_refs, job.size_ratio_max):
        log.debug("search of frame %d: a template's keypoints place it at %s, refused: its size against %s",
                  job.frame.index, [round(v) for v in geo.box.as_list()], job.size_refs)  # fmt: skip
    elif geo is not None:
        where = [round(v) for v in geo.box.as_list()]
        log.debug("search of frame %d: a template's keypoints place it at %s (%d inliers, confidence %.3f)",
                  job.frame.index, where, geo.inliers, geo.confidence)  # fmt: skip
        found = _found("search", job, geo.box, None, geo.confidence)
        found.evidence = "geometry"
        return found
    if job.appearance is not None:
        hit = quick_find(detector, job.frame, job.query_vec, job.appearance, job.accept, tried=tried)
        if hit is not None and acceptable(job, detector, hit.box, hit.score, tried):
            log.debug(
                "search of frame %d: quick hit %.2f (ncc %.2f) at %s in %.0f ms", job.frame.index, hit.score,
                hit.ncc, [round(v) for v in hit.box.as_list()], (time.perf_counter() - t0) * 1e3,
            )  # fmt: skip
            return _found("search", job, hit.box, None, hit.score)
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
        if score >= job.accept and acceptable(job, detector, d.box, score, tried):
            log.debug("search of frame %d: found %.2f at %s in %.0f ms", job.frame.index, score,
                      [round(v) for v in d.box.as_list()], (time.perf_counter() - t0) * 1e3)  # fmt: skip
            return _found("search", job, d.box, d.mask, score)
        tried.append(f"region {[round(v) for v in d.box.as_list()]} {score:.2f}")
    log.debug("search of frame %d: nothing in %.0f ms (accept %.2f: %s)", job.frame.index,
              (time.perf_counter() - t0) * 1e3, job.accept, "; ".join(tried) or "no region")  # fmt: skip
    return Result("search", job.generation, job.frame.index, 0.0)


def _geometric(job: Job, templates: tuple[Any, ...] | None = None) -> GeoMatch | None:
    """The first template placement on the job's frame that the matcher accepts, else None."""
    if job.geometry is None:
        return None
    for feats in job.templates if templates is None else templates:
        hit = job.geometry.match(feats, job.frame.image)
        if job.geometry.accepted(hit):
            return hit
    return None


def _found(kind: str, job: Job, box: Box, mask: Mask | None, score: float) -> Result:
    """A result for an object found at `box` on the job's frame, to be tracked from there (follow)."""
    return Result(kind, job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score, follow=True)


def _template_features(job: Job, queries: list[Any], encodings: list[Any]) -> tuple[Any, ...]:
    """The keypoints of the template queries (on their object masks), () without a matcher."""
    if job.geometry is None:
        return ()
    return tuple(
        job.geometry.features(q.image, getattr(e, "object_mask", None))
        for q, e in zip(queries, encodings, strict=True)
        if isinstance(q, Template)
    )


def _encode_all(job: Job, detector: DetectorLike) -> tuple[list[Query], list[QueryEncoding]]:
    """(queries, encodings) on the job's frame. A text query that names nothing on it is left out when
    other queries remain (they combine as before); alone, its TextNotFoundError is the job's answer."""
    queries: list[Query] = []
    encodings: list[QueryEncoding] = []
    for q in job.queries:
        try:
            if isinstance(q, Text):  # SAM's grid, CLIP, DINO: a cancel stops it between them
                encodings.append(detector.encode(job.frame, q, between=partial(checkpoint, job)))
            else:
                encodings.append(detector.encode(job.frame, q))
            queries.append(q)
        except TextNotFoundError as exc:
            if len(job.queries) == 1:
                raise
            log.debug("acquisition of frame %d: text query left out: %s", job.frame.index, exc)
        checkpoint(job)
    if not queries:
        raise TextNotFoundError(
            f"no region of frame {job.frame.index} looks like any of the text queries", 0.0
        )
    return queries, encodings


def _look(queries: list[Query], encodings: list[QueryEncoding]) -> np.ndarray | None:
    """Result.look: the first template query's object in its picture, grey, cut to its mask's bounding box
    (the whole picture without a mask); None without a template (or one too small to correlate)."""
    for q, e in zip(queries, encodings, strict=True):
        if isinstance(q, Template):
            h, w = q.image.shape[:2]
            mask = getattr(e, "object_mask", None)
            ys, xs = np.nonzero(mask) if mask is not None and mask.any() else ([0, h - 1], [0, w - 1])
            return appearance_crop(q.image, Box(float(min(xs)), float(min(ys)), max(xs) + 1.0, max(ys) + 1.0))
    return None


def _acquire(job: Job, detector: DetectorLike) -> Result:
    """Encode the queries on the job's frame; the first click/box gives the region, else detection.

    Besides the descriptors, the result carries the calibration's first samples on this frame: the found
    box's own similarity to the memory it starts (`box_score`) and the negatives around and away from it.
    A template's best region is the answer only when it is plausible in size (job.max_area_px).
    """
    try:
        queries, encodings = _encode_all(job, detector)
    except TextNotFoundError as exc:  # the words name nothing here: an answer, said as such
        return Result("acquire", job.generation, job.frame.index, 0.0, not_found=str(exc))
    templates, look = _template_features(job, queries, encodings), _look(queries, encodings)
    checkpoint(job)
    # The operator's own click or box before a region CLIP found for words (a guess of a model).
    located = sorted(
        ((i, e) for i, e in enumerate(encodings) if e.box is not None),
        key=lambda p: isinstance(queries[p[0]], Text),
    )
    geo = None if located else _geometric(job, templates)
    evidence = "operator" if located else "appearance"
    box: Box  # every branch that goes on sets it
    if located:
        chosen, enc = located[0]
        box, mask, score, original, region = enc.box, enc.mask, 1.0, enc.descriptor, None  # type: ignore[assignment]  # located: a box
        if isinstance(queries[chosen], Text):  # CLIP found it: a probability, not the operator's word
            score, evidence = enc.score, "text"
    elif geo is not None:  # a template's keypoints placed it: a probability, whatever DINO says
        chosen, box, mask, score, evidence = 0, geo.box, None, geo.confidence, "geometry"
        log.debug("acquisition of frame %d: a template's keypoints place it at %s (%d inliers, %s)",
                  job.frame.index, [round(v) for v in box.as_list()], geo.inliers, geo.method)  # fmt: skip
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
                          extras=extras, templates=templates, look=look)  # fmt: skip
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
    return Result(
        "acquire", job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score,
        descriptor=region, box_descriptor=box_desc, original=original, extras=extras, follow=job.catch_up,
        tracked_to=job.frame.index, negatives=negs, hard=hard, box_score=own, evidence=evidence,
        templates=templates, look=look,
        look_scores=look_scores(job.frame, box, look) if evidence == "appearance" else None,
    )  # fmt: skip
