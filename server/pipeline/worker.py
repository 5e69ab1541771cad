"""TrackSession's slow path: jobs, results, the single-slot worker thread, the frame buffer, catching a
tracker up through buffered frames, and the jobs themselves (acquire, check, search).

The frame buffer keeps the fast path's recent frames so a result computed on an older frame can be carried
forward to the present. It knows where it cannot: frames that fell out of it (older than its capacity) and
breaks in the stream that its owner marked (`mark_break`: the video source reconnected; the caller knows,
the buffer cannot: in offline use frames also arrive seconds apart while the caller waits for the worker).
A catch-up never steps across such a gap; it reports it instead, and the session searches the current
frames.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.pipeline.quickfind import appearance_crop, ncc_at, quick_find
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Frame, Mask, Query

log = logging.getLogger(__name__)

DRIFT_MARGIN = 0.1
DRIFT_OWN_NCC = 0.45  # the tracked box's correlation with the anchor below this: it may have drifted
DRIFT_HIT_NCC = 0.7  # ...and quickfind must place the anchor elsewhere at least this well to re-centre
"""A drift check re-centres the tracker only on a detection whose similarity beats the tracked box's
Detector.match_in_box by this much (both are pooled against the same descriptor)."""


@dataclass
class Job:
    """One unit of slow-path work.

    Attributes:
        kind: "acquire" (encode queries), "check" (DINO-describe the tracked box), "search" (detect the
            memory's descriptor: re-detection, or the acquisition's search when its result could not be
            carried forward).
        generation: the session's target/search generation when submitted (stale results are dropped).
        frame: the frame to work on.
        queries: acquire: the operator's queries.
        box: check: the tracked box on `frame`, XYXY pixels.
        query_vec: search/check: (384,) float32 unit (mask-pooled) descriptor to look for.
        accept: search: least similarity of a detection; check: of a drift detection.
        drift: check: also look for the object away from the tracked box (auto level).
        appearance: search/check: (h, w) uint8 grey crop of the target as first verified after the
            operator's query (the session's anchor). A search first tries server.pipeline.quickfind with it
            (no SAM); a check whose box no longer looks like it moves to where quickfind places it.
        full: search: when the quick try fails, run the detector (SAM) too; False: report nothing found.
        size_ref: search: (w, h) pixels of the target's last good box; a detection whose area differs from
            it by more than SIZE_RATIO_MAX either way is refused (a sliver of the target beside an occluder
            is found at the target's similarity, and a tracker started on it loses the rest).
    """

    kind: str
    generation: int
    frame: Frame
    queries: list[Query] = field(default_factory=list)
    box: Box | None = None
    query_vec: np.ndarray | None = None
    accept: float = -1.0
    drift: bool = False
    size_ref: tuple[float, float] | None = None
    appearance: np.ndarray | None = None
    full: bool = True


@dataclass
class Result:
    """What a job produced (applied by the fast path).

    Attributes:
        box: acquire/search: the object's box on the job's frame, XYXY pixels (None: nothing found).
        mask: the object's mask on the job's frame.
        score: search: similarity of the detection; acquire: 1.0 for a click/box, else the detection's;
            check: Detector.match_in_box of the tracked box to job.query_vec (None without one), or a
            drift detection's similarity when `tracker` is set.
        descriptor: check: the tracked box's (384,) box-pooled descriptor (Detector.describe_box);
            acquire: the found region's mask-pooled descriptor or None.
        box_descriptor: acquire: the acquired box's (384,) box-pooled descriptor (the checks' reference).
        original: acquire: the chosen query's (384,) descriptor.
        extras: acquire: the other queries' descriptors.
        tracker: a tracker caught up to frame `tracked_to`, None when it could not be (see `gap`).
        tracked_to: index of the last frame the tracker saw.
        gap: the catch-up could not bridge from the job's frame to the present (frames left the buffer,
            a stream break, or a failed tracker step): the box is stale.
        crop: check: (h, w) uint8 grey crop of the checked box (the session keeps the last one that passed
            as the search's `appearance`).
        error: one line when the job raised.
    """

    kind: str
    generation: int
    frame_index: int
    worker_ms: float
    box: Box | None = None
    mask: Mask | None = None
    score: float | None = None
    descriptor: np.ndarray | None = None
    box_descriptor: np.ndarray | None = None
    original: np.ndarray | None = None
    extras: list[np.ndarray] = field(default_factory=list)
    tracker: BoxTracker | None = None
    tracked_to: int = -1
    gap: bool = False
    crop: np.ndarray | None = None
    error: str | None = None


def one_line(exc: BaseException) -> str:
    """'ExcType: first line of the message'."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class Worker:
    """One daemon thread running jobs from a single slot (a new job replaces a pending one; no backlog)."""

    def __init__(self, run: Callable[[Job], Result], name: str = "track-worker") -> None:
        self._run = run
        self._cond = threading.Condition()
        self._slot: Job | None = None
        self._busy = False
        self._stop = False
        self.results: deque[Result] = deque()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        with self._cond:
            return self._slot is None and not self._busy

    def submit(self, job: Job) -> None:
        with self._cond:
            self._slot = job
            self._cond.notify()

    def wait_idle(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._slot is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def stop(self, timeout_s: float = 30.0) -> None:
        with self._cond:
            self._stop = True
            self._slot = None
            self._cond.notify()
        self._thread.join(timeout_s)

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._slot is None and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                job, self._slot, self._busy = self._slot, None, True
            t0 = time.perf_counter()
            try:
                result = self._run(job)
            except Exception as exc:  # a worker failure must never kill the session
                log.exception("tracking worker failed on a %s job", job.kind)
                result = Result(job.kind, job.generation, job.frame.index, 0.0, error=one_line(exc))
            result.worker_ms = (time.perf_counter() - t0) * 1e3
            self.results.append(result)
            with self._cond:
                self._busy = False
                self._cond.notify_all()


class FrameBuffer:
    """The fast path's recent frames (thread-safe), and where they stop being continuous.

    Args:
        capacity: frames kept (>= 2).
    """

    def __init__(self, capacity: int) -> None:
        self._frames: deque[Frame] = deque(maxlen=max(2, int(capacity)))
        self._lock = threading.Lock()
        self._evicted = -1  # index of the newest frame that left the buffer
        self._break = -1  # index of the first frame after the newest stream break

    def append(self, frame: Frame) -> None:
        with self._lock:
            if len(self._frames) == self._frames.maxlen:
                self._evicted = self._frames[0].index
            self._frames.append(frame)

    def mark_break(self, index: int) -> None:
        """Declare a break before frame `index` (e.g. the caller saw a reconnect)."""
        with self._lock:
            self._break = max(self._break, int(index))

    def since(self, index: int) -> tuple[list[Frame], bool]:
        """The buffered frames newer than `index`, oldest first, and whether they do NOT continue it.

        Returns:
            (frames, gap): gap is True when frames newer than `index` left the buffer or a stream break
            marked after `index`; the frames are then not a continuation of frame `index`.
        """
        with self._lock:
            newer = [f for f in self._frames if f.index > index]
            gap = self._evicted > index or self._break > index
        return newer, gap


def catch_up(
    tracker: BoxTracker, frame: Frame, box: Box, frames: FrameBuffer, steps: int
) -> tuple[BoxTracker | None, int]:
    """Start `tracker` on `frame` at `box` and step it through the frames buffered since (strided).

    Frames keep arriving while this runs; it makes up to 2 * `steps` steps and leaves the last one or two
    frames to the fast path.

    Returns:
        (tracker, index of the last frame it saw), or (None, that index) when it cannot bridge to the
        present: a gap in the buffer (see FrameBuffer.since) or a failed tracker step.
    """
    tracker.init(frame.image, box)
    done, budget = frame.index, 2 * steps
    while budget > 0:
        newer, gap = frames.since(done)
        if gap:
            return None, done
        if len(newer) <= 2:
            break
        stride = max(1, -(-len(newer) // steps))
        chosen = newer[stride - 1 :: stride][:budget]
        budget -= len(chosen)
        for f in chosen:
            ok, _ = tracker.update(f.image)
            if not ok:
                return None, f.index
            done = f.index
    return tracker, done


# ---- the jobs (run on the worker thread) ---------------------------------------------------------------


SIZE_RATIO_MAX = 2.5  # area of a re-detection vs the last good box, either way


def size_consistent(
    box: Box, size_ref: tuple[float, float] | None, ratio_max: float = SIZE_RATIO_MAX
) -> bool:
    """Whether `box`'s area is within ratio_max (either way) of the reference (w, h); True without one."""
    if size_ref is None:
        return True
    ref = max(size_ref[0], 1.0) * max(size_ref[1], 1.0)
    area = max(box.x1 - box.x0, 1.0) * max(box.y1 - box.y0, 1.0)
    return 1.0 / ratio_max <= area / ref <= ratio_max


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
    assert job.query_vec is not None
    t0 = time.perf_counter()
    if job.appearance is not None:
        hit = quick_find(detector, job.frame, job.query_vec, job.appearance, job.accept)
        if hit is not None and size_consistent(hit.box, job.size_ref):
            log.debug(
                "search of frame %d: quick hit %.2f (ncc %.2f) at %s in %.0f ms", job.frame.index, hit.score,
                hit.ncc, [round(v) for v in hit.box.as_list()], (time.perf_counter() - t0) * 1e3,
            )  # fmt: skip
            return _found("search", job, hit.box, None, hit.score, frames, new_tracker, steps)
        if not job.full:
            ms = (time.perf_counter() - t0) * 1e3
            log.debug("search of frame %d: no quick hit in %.0f ms", job.frame.index, ms)
            return Result("search", job.generation, job.frame.index, 0.0)
    detected = detector.detect(job.frame, job.query_vec[None, :])
    log.debug(
        "search of frame %d: best %s (accept %.2f) in %.0f ms", job.frame.index,
        f"{detected[0].score:.2f} at {[round(v) for v in detected[0].box.as_list()]}" if detected else "none",
        job.accept, (time.perf_counter() - t0) * 1e3,
    )  # fmt: skip
    found = [d for d in detected if d.score >= job.accept and size_consistent(d.box, job.size_ref)]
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


def _appearance_drift(job: Job, detector: Any, result: Result, own: float) -> bool:
    """Whether the tracked box (anchor correlation `own`) lost the target's look while quickfind places
    the anchor clearly elsewhere. Sets result.box and .score to that place.

    The DINO score of a box cannot tell a small target from look-alike ground (a 40 px cup and dark
    patches of grass both score 0.85-0.93), but its grey appearance can: on simulator sequences the cup's
    anchor correlates 0.92 (median) with the cup and at most 0.59 with grass.
    """
    assert job.appearance is not None
    assert job.box is not None
    assert job.query_vec is not None
    if own >= DRIFT_OWN_NCC:
        return False
    hit = quick_find(detector, job.frame, job.query_vec, job.appearance, job.accept, min_ncc=DRIFT_HIT_NCC)
    if hit is None or iou(hit.box, job.box) >= 0.3:
        log.debug("check of frame %d: box ncc %.2f, no better place for the appearance", job.frame.index, own)
        return False
    log.debug("check of frame %d: box ncc %.2f, the appearance is at %s (ncc %.2f, match %.2f)",
              job.frame.index, own, [round(v) for v in hit.box.as_list()], hit.ncc, hit.score)  # fmt: skip
    result.box, result.score = hit.box, hit.score
    return True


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
    if anchor is not None and _appearance_drift(job, detector, result, own):
        result.tracker, result.tracked_to = catch_up(new_tracker(), job.frame, result.box, frames, steps)
        result.gap = result.tracker is None
        return result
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
        tracker, done = catch_up(new_tracker(), job.frame, best.box, frames, steps)
        result.box, result.mask, result.score = best.box, best.mask, best.score
        result.tracker, result.tracked_to = tracker, done
        result.gap = tracker is None
    return result
