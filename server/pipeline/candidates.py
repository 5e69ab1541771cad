"""The tests a found region passes before it is the target: a plausible size, and for a search or a drift
check's candidate, standing out of its frame and resembling no remembered look-alike more than the target;
and the calibration's negatives of a box (server.pipeline.calibration.negative_boxes, scored as the target).

Pixels: XYXY, x right, y down, on the job's frame.
"""

from __future__ import annotations

import numpy as np

from server.pipeline.calibration import negative_boxes, search_prior, stands_out
from server.pipeline.detector_like import DetectorLike
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import look_in_boxes
from server.pipeline.types import Box, Frame
from server.pipeline.worker import Job

HARD_NEGATIVES = 2  # the hardest negatives of a frame offered to the distractor memory


def size_consistent(
    box: Box,
    size_refs: tuple[tuple[float, float], ...],
    ratio_max: float = TrackPolicy.size_ratio_max,
    max_area_px: float = float("inf"),
) -> bool:
    """Whether `box`'s area is within ratio_max (either way) of any reference (w, h) (True without one) and
    at most `max_area_px`."""
    area = max(box.width, 1.0) * max(box.height, 1.0)
    if area > max_area_px:
        return False
    if not size_refs:
        return True
    ratios = [area / (max(w, 1.0) * max(h, 1.0)) for w, h in size_refs]
    return any(1.0 / ratio_max <= r <= ratio_max for r in ratios)


def negatives(
    detector: DetectorLike, frame: Frame, box: Box, query: np.ndarray, hard_above: float = float("inf")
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


def look_scores(frame: Frame, box: Box, look: np.ndarray | None) -> tuple[float, np.ndarray] | None:
    """(box's, its negatives' (N,)) correlation with a template's object picture `look`
    (quickfind.look_in_boxes) on the boxes `negatives` scores, for calibration.stands_out; None without
    one."""
    if look is None:
        return None
    scores = look_in_boxes(
        frame.image, [box, *negative_boxes(box, frame.width, frame.height, seed=frame.index)], look
    )
    return float(scores[0]), scores[1:]


def acceptable(job: Job, detector: DetectorLike, box: Box, score: float, tried: list[str]) -> bool:
    """Size and distractor tests of a search candidate whose similarity `score` reached job.accept."""
    where = [round(v) for v in box.as_list()]
    if not size_consistent(box, job.size_refs, job.size_ratio_max, job.max_area_px):
        tried.append(f"{where} {score:.2f} refused: size")
        return False
    if job.stand_out is not None and job.query_vec is not None:  # scored like its negatives and checks
        negs, _ = negatives(detector, job.frame, box, job.query_vec)
        own = float(detector.match_in_box(job.frame, job.query_vec, box))
        # a search's candidate: one of the frame's places of its own size (the target's may not be known)
        frame_area = job.frame.width * job.frame.height
        prior = search_prior(box.area, frame_area) if job.kind == "search" else job.prior
        look = look_scores(job.frame, box, job.look)
        if not stands_out(own, negs, job.stand_out, prior, look):
            seen = f" (template look {look[0]:.2f})" if look is not None else ""
            tried.append(f"{where} {score:.2f}{seen} refused: does not stand out of its frame")
            return False
    if job.calibration is not None and job.box_query is not None and len(job.calibration.distractors):
        desc = detector.describe_box(job.frame, box)
        if job.calibration.resembles_distractor(desc, float(desc @ job.box_query)):
            tried.append(f"{where} {score:.2f} refused: resembles a known look-alike")
            return False
    return True
