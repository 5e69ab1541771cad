"""The slow path's jobs, run on the worker thread: acquire (encode the operator's queries), check (verify the
tracked box, re-centre a drifted tracker) and search (re-detection: quickfind first, then the detector).

Every found object comes with a tracker caught up through the session's frame buffer (worker.catch_up).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.pipeline.quickfind import QuickHit, appearance_crop, ncc_at, quick_find
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Mask
from server.pipeline.worker import FrameBuffer, Job, Result, catch_up

log = logging.getLogger(__name__)

DRIFT_MARGIN = 0.1
DRIFT_OWN_NCC = 0.45  # the tracked box's correlation with the anchor below this: it may have drifted
DRIFT_HIT_NCC = 0.7  # ...and quickfind must place the anchor elsewhere at least this well to re-centre
SIZE_RATIO_MAX = 2.5  # area of a re-detection vs the last good box, either way


def size_consistent(
    box: Box, size_refs: tuple[tuple[float, float], ...], ratio_max: float = SIZE_RATIO_MAX
) -> bool:
    """Whether `box`'s area is within ratio_max (either way) of any reference (w, h); True without one."""
    if not size_refs:
        return True
    area = max(box.x1 - box.x0, 1.0) * max(box.y1 - box.y0, 1.0)
    ratios = [area / (max(w, 1.0) * max(h, 1.0)) for w, h in size_refs]
    return any(1.0 / ratio_max <= r <= ratio_max for r in ratios)


def run_job(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """Run one job with the detector; trackers for found objects are caught up through `frames`.

    Args:
        job: the job.
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region, describe_box,
            peak_elsewhere).
        frames: the fast path's frame buffer.
        new_tracker: makes an uninitialised BoxTracker.
        steps: catch-up steps per round (see catch_up).
    """
    if job.kind == "check":
        return _check(job, detector, frames, new_tracker, steps)
    if job.kind == "acquire":
        return _acquire(job, detector, frames, new_tracker, steps)
    return _search(job, detector, frames, new_tracker, steps)


def _search(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """Re-detection: quickfind with the anchor first (no SAM), then, on a full pass, the detector."""
    assert job.query_vec is not None
    t0 = time.perf_counter()
    if job.appearance is not None:
        tried: list[str] = []
        quick = job.accept if job.quick_accept is None else job.quick_accept
        hit = quick_find(detector, job.frame, job.query_vec, job.appearance, quick, tried=tried)
        if hit is not None and not size_consistent(hit.box, job.size_refs):
            tried.append(f"hit {[round(v) for v in hit.box.as_list()]} refused: size")
            hit = None
        if hit is not None:
            log.debug(
                "search of frame %d: quick hit %.2f (ncc %.2f) at %s in %.0f ms", job.frame.index, hit.score,
                hit.ncc, [round(v) for v in hit.box.as_list()], (time.perf_counter() - t0) * 1e3,
            )  # fmt: skip
            return _found("search", job, hit.box, None, hit.score, frames, new_tracker, steps)
        if not job.full:
            ms = (time.perf_counter() - t0) * 1e3
            why = "; ".join(tried) or "no DINO peak"
            log.debug("search of frame %d: no quick hit in %.0f ms (accept %.2f: %s)", job.frame.index, ms,
                      quick, why)  # fmt: skip
            return Result("search", job.generation, job.frame.index, 0.0)
    detected = detector.detect(job.frame, job.query_vec[None, :])
    log.debug(
        "search of frame %d: best %s (accept %.2f) in %.0f ms", job.frame.index,
        f"{detected[0].score:.2f} at {[round(v) for v in detected[0].box.as_list()]}" if detected else "none",
        job.accept, (time.perf_counter() - t0) * 1e3,
    )  # fmt: skip
    found = [d for d in detected if d.score >= job.accept and size_consistent(d.box, job.size_refs)]
    if not found:
        return Result("search", job.generation, job.frame.index, 0.0)
    best = found[0]
    return _found("search", job, best.box, best.mask, best.score, frames, new_tracker, steps)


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
    tracker, done = catch_up(new_tracker(), job.frame, box, frames, steps)
    return Result(
        kind, job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score, tracker=tracker,
        tracked_to=done, gap=tracker is None,
    )  # fmt: skip


def _acquire(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """Encode the queries on the job's frame; the first click/box gives the region, else detection."""
    encodings = [detector.encode(job.frame, q) for q in job.queries]
    located = [(i, e) for i, e in enumerate(encodings) if e.box is not None]
    if located:
        chosen, enc = located[0]
        box, mask, score, original, region = enc.box, enc.mask, 1.0, enc.descriptor, None
    else:
        # every query row (a template has one per scale) with the encoding it came from
        rows = [(i, q) for i, e in enumerate(encodings) for q in e.queries()]
        found = detector.detect(job.frame, np.stack([q for _, q in rows]))
        if not found:
            return Result("acquire", job.generation, job.frame.index, 0.0)
        best = found[0]
        (chosen, original), box, mask, score = rows[best.query_index], best.box, best.mask, best.score
        region = detector.describe_region(job.frame, best.box).descriptor
    extras = [e.descriptor for i, e in enumerate(encodings) if i != chosen]
    box_desc = detector.describe_box(job.frame, box)  # the frame's DINO features are cached by now
    tracker, done = catch_up(new_tracker(), job.frame, box, frames, steps)
    return Result(
        "acquire", job.generation, job.frame.index, 0.0, box=box, mask=mask, score=score,
        descriptor=region, box_descriptor=box_desc, original=original, extras=extras, tracker=tracker,
        tracked_to=done, gap=tracker is None,
    )  # fmt: skip


def _appearance_drift(job: Job, detector: Any, own: float) -> QuickHit | None:
    """Where quickfind places the anchor clearly away from the tracked box, when that box (anchor
    correlation `own`) lost the target's look; None when it did not, or the anchor is nowhere better.

    The DINO score of a box cannot tell a small target from look-alike ground (a 40 px cup and dark
    patches of grass both score 0.85-0.93), but its grey appearance can: on simulator sequences the cup's
    anchor correlates 0.92 (median) with the cup and at most 0.59 with grass.
    """
    assert job.appearance is not None
    assert job.box is not None
    assert job.query_vec is not None
    if own >= DRIFT_OWN_NCC:
        return None
    hit = quick_find(detector, job.frame, job.query_vec, job.appearance, job.accept, min_ncc=DRIFT_HIT_NCC)
    if hit is None or iou(hit.box, job.box) >= 0.3:
        log.debug("check of frame %d: box ncc %.2f, no better place for the appearance", job.frame.index, own)
        return None
    log.debug("check of frame %d: box ncc %.2f, the appearance is at %s (ncc %.2f, match %.2f)",
              job.frame.index, own, [round(v) for v in hit.box.as_list()], hit.ncc, hit.score)  # fmt: skip
    return hit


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
    """A check's result moved to `box` on the job's frame, with a tracker caught up from there."""
    result.box, result.mask, result.score = box, mask, score
    result.tracker, result.tracked_to = catch_up(new_tracker(), job.frame, box, frames, steps)
    result.gap = result.tracker is None
    return result


def _check(
    job: Job, detector: Any, frames: FrameBuffer, new_tracker: Callable[[], BoxTracker], steps: int
) -> Result:
    """DINO-describe the tracked box (no SAM); look for the object elsewhere when the similarity map says so.

    The check costs one DINO pass. With `job.drift` (auto level), when the similarity map to it peaks
    away from the tracked box (Detector.peak_elsewhere), a detection runs on the same frame; when its best
    detection (similarity >= job.accept) lies elsewhere than the tracked box (IoU < 0.5) and matches
    clearly better than the tracked box does (by DRIFT_MARGIN), the result carries it with a caught-up
    tracker: the tracker drifted (onto the ground beside a small target, typically) and the session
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
    if not job.drift:
        return result
    anchor = job.appearance
    own = ncc_at(job.frame.image, job.box, anchor) if anchor is not None else -1.0
    hit = _appearance_drift(job, detector, own) if anchor is not None else None
    if hit is not None:
        return _recentre(result, hit.box, None, hit.score, job, frames, new_tracker, steps)
    if not detector.peak_elsewhere(job.frame, job.query_vec, job.box):
        return result
    found = [d for d in detector.detect(job.frame, job.query_vec[None, :]) if d.score >= job.accept]
    if found and iou(found[0].box, job.box) < 0.5 and found[0].score >= result.score + DRIFT_MARGIN:
        best = found[0]
        theirs = ncc_at(job.frame.image, best.box, anchor) if anchor is not None else None
        log.debug("check of frame %d: detection elsewhere %.2f vs %.2f in the box, anchor ncc %s vs %.2f",
                  job.frame.index, best.score, result.score, theirs, own)  # fmt: skip
        if theirs is not None and theirs < own + DRIFT_MARGIN:
            return result  # it does not look more like the target than the tracked box
        return _recentre(result, best.box, best.mask, best.score, job, frames, new_tracker, steps)
    return result
