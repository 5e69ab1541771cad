"""TrackSession's slow path: jobs, results, the single-slot worker thread, the frame buffer and catching a
tracker up through buffered frames (the jobs themselves, acquire, check and search, are in
server.pipeline.jobs and server.pipeline.check).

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

from server.pipeline.calibration import Calibration
from server.pipeline.errors import one_line
from server.pipeline.priority import lower_this_thread, name_this_thread
from server.pipeline.quickfind import appearance_crop
from server.pipeline.track import BoxTracker
from server.pipeline.types import Box, Frame, Mask, Query

log = logging.getLogger(__name__)

CATCHUP_MAX_STRIDE = 2  # a catch-up steps the tracker on at least every 2nd buffered frame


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
        drift: check: also look for the object away from the tracked box (auto level); a detection there
            is taken only as a search's candidate would be (the fields marked search/check).
        appearance: search/check: (h, w) uint8 grey crop of the target as first verified after the
            operator's query (the session's anchor). A search first tries server.pipeline.quickfind with it
            (no SAM); a check whose box no longer looks like it moves to where quickfind places it.
        full: search: when the quick try fails, run the detector (SAM) too; False: report nothing found.
        box_query: search/check: (384,) unit mean of the box memory (box-pooled descriptors of the target),
            for the distractor test (Calibration.resembles_distractor).
        calibration: search/check: the target's score model; a candidate resembling a known look-alike more
            than the target is refused.
        max_area_px: search/check: a candidate's box larger than this is the background's mask, never the
            target.
        catch_up: acquire: False when the fast path already tracks the operator's box (a box query):
            no tracker is started, only the descriptors and the calibration samples are computed.
        stand_out: search/check: when set (a probability), a candidate must also stand out of its own frame's
            negatives with this confidence (calibration.stands_out): the target has no positives yet.
        look: search/check: (h, w) uint8 grey picture of a template query's object (Result.look); while
            the target has no positives, a candidate's and a check's box stand out on it as well.
        prior: check: the probability, before its score, that the checked box is the target (a first check
            of a search's pick: calibration.search_prior; else 0.5); search: the prior its `accept` was set
            at, from the target's size (each candidate stands out at the prior of its own size).
        hard_above: check: a negative scoring at least this is a look-alike of the target; its box
            descriptor comes back in Result.hard for the distractor memory.
        cancelled: set by Worker.cancel (a new query or a clear): the job stops at its next stage and
            returns an empty result, so the worker is free at once (a large picture's acquisition).
        geometry: acquire/search: a server.pipeline.geometry.GeometryMatcher, used where the jobs run (a
            model process replaces it by its own).
        templates: search: the template queries' keypoints (geometry.TemplateFeatures); a placement the
            matcher accepts is the target, whatever DINO says (its confidence is a probability).
        size_ratio_max: search/check: see size_refs (TrackPolicy.size_ratio_max).
        size_refs: search/check: (w, h) pixels of the target's last good box and of the box it was acquired
            at; a detection whose area differs from all of them by more than size_ratio_max either way is
            refused (a sliver of the target beside an occluder is found at the target's similarity, and a
            tracker started on it loses the rest). Two, because either may be off: a check's re-centring
            gave a 52x69 px last good box to a 35 px robot, and its search refused the robot 5 times.
    """

    kind: str
    generation: int
    frame: Frame
    queries: list[Query] = field(default_factory=list)
    box: Box | None = None
    query_vec: np.ndarray | None = None
    accept: float = -1.0
    drift: bool = False
    size_refs: tuple[tuple[float, float], ...] = ()
    appearance: np.ndarray | None = None
    full: bool = True
    box_query: np.ndarray | None = None
    calibration: Calibration | None = None
    max_area_px: float = float("inf")
    size_ratio_max: float = 2.5
    catch_up: bool = True
    stand_out: float | None = None
    look: np.ndarray | None = None
    prior: float = 0.5
    hard_above: float = float("inf")
    geometry: Any = None
    templates: tuple[Any, ...] = ()
    cancelled: threading.Event = field(default_factory=threading.Event)


class JobCancelledError(Exception):
    """The job's `cancelled` event was set: stop at this stage."""


def checkpoint(job: Job) -> None:
    """Raise JobCancelledError when the job was cancelled (called between model stages)."""
    if job.cancelled.is_set():
        raise JobCancelledError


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
        follow: the box wants a tracker started on the job's frame and caught up to the present (set by the
            job, done by `caught_up` on the session's side of a model process: trackers and the frame buffer
            live there).
        tracker: a tracker caught up to frame `tracked_to`, None when it could not be (see `gap`).
        tracked_to: index of the last frame the tracker saw.
        gap: the catch-up could not bridge from the job's frame to the present (frames left the buffer,
            a stream break, or a failed tracker step): the box is stale.
        negatives: acquire/check: (N,) similarities of boxes of the target's size clear of it on the same
            frame (calibration.negative_boxes), scored like the target (Detector.match_in_box).
        hard: acquire/check: (similarity, box descriptor) of the hardest negatives (distractor memory).
        evidence: acquire/search: "geometry" when a template's keypoints placed the box, "operator" for a
            click or box, "text" for a region CLIP found for a text query, else "appearance" (DINO).
        templates: acquire: the template queries' keypoints, for the searches (Job.templates).
        box_score: check: the tracked box's own similarity when `score` is a detection elsewhere;
            acquire: the acquired box's own similarity, scored like a check (a first positive).
        refit: check: `box` is the tracked box refitted to SAM's mask of its object (TrackPolicy.refit_box):
            the same target, the check judged on `box_score` as usual.
        crop: check: (h, w) uint8 grey crop of the checked box (the session keeps the last one that passed
            as the search's `appearance`); acquire: the operator's acquired box's crop on the job's frame
            when the catch-up could not carry it (`gap`; set by caught_up).
        look: acquire: (h, w) uint8 grey crop of the chosen template query's object in its picture (its
            mask's bounding box; the whole picture without a mask), None for other queries.
        look_scores: acquire/check: (the box's, its negatives' (N,)) correlation with the look
            (quickfind.look_in_boxes, NaN where not scored), when the job had a look; else None.
        not_found: acquire: why nothing was found when that is an answer, not a failure (a text query that
            names nothing on its frame); the session goes idle saying it.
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
    follow: bool = False
    refit: bool = False
    tracker: BoxTracker | None = None
    tracked_to: int = -1
    gap: bool = False
    crop: np.ndarray | None = None
    negatives: np.ndarray | None = None
    hard: list[tuple[float, np.ndarray]] = field(default_factory=list)
    box_score: float | None = None
    evidence: str = "appearance"
    templates: tuple[Any, ...] = ()
    look: np.ndarray | None = None
    look_scores: tuple[float, np.ndarray] | None = None
    not_found: str | None = None
    error: str | None = None


class Worker:
    """One daemon thread running jobs from a single slot (a new job replaces a pending one; no backlog)."""

    def __init__(self, run: Callable[[Job], Result], name: str = "track-worker", nice: int = 0) -> None:
        """Args:
        run: runs one job (on this worker's thread).
        name: the thread's name.
        nice: the thread lowers its priority by this much before any job (server.pipeline.priority).
        """
        self._run = run
        self._nice = int(nice)
        self._cond = threading.Condition()
        self._slot: Job | None = None
        self._running: Job | None = None
        self._busy = False
        self._stop = False
        self.results: deque[Result] = deque()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        with self._cond:
            return self._slot is None and not self._busy

    def cancel(self) -> None:
        """Drop the pending job and tell the running one to stop at its next stage (Job.cancelled)."""
        with self._cond:
            self._slot = None
            if self._running is not None:
                self._running.cancelled.set()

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
        name_this_thread()
        lower_this_thread(self._nice)
        while True:
            with self._cond:
                while self._slot is None and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                job, self._slot, self._busy = self._slot, None, True
                assert job is not None  # the wait ends on a job or a stop, and a stop returned
                self._running = job
            t0 = time.perf_counter()
            try:
                result = self._run(job)
            except Exception as exc:  # a worker failure must never kill the session
                log.exception("tracking worker failed on a %s job", job.kind)
                result = Result(
                    job.kind, job.generation, job.frame.index, 0.0, error=one_line(exc, typed=True)
                )
            result.worker_ms = (time.perf_counter() - t0) * 1e3
            self.results.append(result)
            with self._cond:
                self._busy, self._running = False, None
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

    def at(self, index: int) -> Frame | None:
        """The buffered frame `index` when the frames since it are continuous (no eviction, no break)."""
        with self._lock:
            if self._evicted >= index or self._break > index:
                return None
            return next((f for f in self._frames if f.index == index), None)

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
    tracker: BoxTracker,
    frame: Frame,
    box: Box,
    frames: FrameBuffer,
    steps: int,
    stop: threading.Event | None = None,
    leave: int = 2,
) -> tuple[BoxTracker | None, int]:
    """Start `tracker` on `frame` at `box` and step it through the frames buffered since.

    Between two steps it skips at most CATCHUP_MAX_STRIDE - 1 frames (none when `steps` steps cover the
    backlog): a tracker searches only near its last box, and the strided catch-up that skipped to every
    7th frame after a 1.4 s detection lost a 35 px target moving 4-10 px a frame every time (gcs.log of a
    turtle click run: four re-centrings in a row, each adopted on grass). Frames keep arriving while this
    runs; it goes on until it is within `leave` frames of the newest (left to the fast path): a backlog is
    bounded by the buffer (older frames leave it: a gap), and a tracker handed over further behind would
    make one blind jump across the rest on the fast path.

    `stop` (a job's `cancelled`): when set, it gives up before its next step (a new query or a clear
    does not wait for a catch-up of the old target). `leave` 0: on the fast path itself, to the newest.

    Returns:
        (tracker, index of the last frame it saw), or (None, that index) when it cannot bridge to the
        present: a gap in the buffer (see FrameBuffer.since), a failed tracker step, or `stop` set.
    """
    tracker.init(frame.image, box)
    done = frame.index
    while True:
        newer, gap = frames.since(done)
        if gap:
            return None, done
        if len(newer) <= leave:
            break
        stride = min(CATCHUP_MAX_STRIDE, max(1, -(-len(newer) // steps)))
        for f in newer[stride - 1 :: stride]:
            if stop is not None and stop.is_set():
                return None, done
            ok, _ = tracker.update(f.image)
            if not ok:
                return None, f.index
            done = f.index
    return tracker, done


def caught_up(
    result: Result,
    job: Job,
    frames: FrameBuffer,
    new_tracker: Callable[[], BoxTracker],
    steps: int,
) -> Result:
    """`result` with the tracker its box wants (Result.follow): started on the job's frame at `result.box`
    and caught up through `frames` (catch_up); `gap` when it could not be. An acquisition that could not be
    carried comes back, when the operator placed its box, with that box's crop on its frame (Result.crop):
    the session re-finds the target with it on the present frames. Others come back as they are."""
    if result.follow and result.box is not None:
        result.tracker, result.tracked_to = catch_up(
            new_tracker(), job.frame, result.box, frames, steps, job.cancelled
        )
        result.gap = result.tracker is None
        operator = result.kind == "acquire" and result.evidence == "operator"  # only its object is an anchor
        if result.gap and operator and result.crop is None:
            result.crop = appearance_crop(job.frame.image, result.box)
    return result
