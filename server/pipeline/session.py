"""TrackSession: the two-rate tracking state machine (idle -> acquiring -> tracking -> lost -> redetecting).

Fast path: `update(frame)` runs the box tracker on every frame, applies whatever the worker has finished
and returns a TrackState; it never waits for the worker. Slow path: ONE worker thread with a single-slot
job queue (a new job replaces a pending one; never a backlog) runs the models: acquisition (encode the
queries on the first frame after `set_queries`), memory checks every tau frames (describe the tracked box,
compare it with the memory: verification), and re-detection.

Re-detection levels:
- tracker: only the tracker. On tracker failure the state is LOST and no box is reported; the tracker keeps
  being updated every frame and the state returns to TRACKING when it reports success again; after
  `reinit_frames` lost frames it is re-initialised from its last good box. Memory checks still run and give
  the score, but a low similarity never declares loss.
- operator: on loss (tracker failure or failed verification) the state is LOST until new queries arrive.
- auto: on loss the state is LOST for that frame, then REDETECTING: detection with the memory's mean
  descriptor runs on fresh frames until the object is found, then the tracker is re-initialised.

Applying a result computed on frame k at a later frame j: the worker initialises a tracker on frame k with
the result's box and steps it through the frames buffered since k (a few strided steps) up to the newest one
it has; the fast path adopts that caught-up tracker and updates it on frame j. When the session's own
tracker is running and its box on frame j overlaps the caught-up box (IoU >= `overlap_iou`), the fresher
running tracker is kept instead.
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

from server.pipeline.memory import DescriptorMemory
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Frame, Mask, Query, RedetectLevel, TrackState, TrackStatus

log = logging.getLogger(__name__)


@dataclass
class _Job:
    kind: str  # "acquire" | "check" | "redetect"
    generation: int
    frame: Frame
    queries: list[Query] = field(default_factory=list)
    box: Box | None = None
    query_vec: np.ndarray | None = None
    accept: float = -1.0


@dataclass
class _Result:
    kind: str
    generation: int
    frame_index: int
    worker_ms: float
    box: Box | None = None
    mask: Mask | None = None
    score: float | None = None
    descriptor: np.ndarray | None = None
    original: np.ndarray | None = None
    extras: list[np.ndarray] = field(default_factory=list)
    tracker: BoxTracker | None = None
    tracked_to: int = -1
    error: str | None = None


class _Worker:
    """One daemon thread running jobs from a single slot (newest wins)."""

    def __init__(self, run: Callable[[_Job], _Result], name: str = "track-worker") -> None:
        self._run = run
        self._cond = threading.Condition()
        self._slot: _Job | None = None
        self._busy = False
        self._stop = False
        self.results: deque[_Result] = deque()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        with self._cond:
            return self._slot is None and not self._busy

    def submit(self, job: _Job) -> None:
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
                result = _Result(job.kind, job.generation, job.frame.index, 0.0, error=_one_line(exc))
            result.worker_ms = (time.perf_counter() - t0) * 1e3
            self.results.append(result)
            with self._cond:
                self._busy = False
                self._cond.notify_all()


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class TrackSession:
    """Tracks one object through a frame stream with a detector on a worker thread.

    Thread-safety: `update` is called from one thread (the frame loop); `set_queries`, `clear` and the
    read-only properties may be called from any thread.
    """

    def __init__(
        self,
        detector: Any,
        *,
        redetect: RedetectLevel | str = RedetectLevel.AUTO,
        tracker: str = "csrt",
        tau_frames: int = 10,
        loss_threshold: float = 0.75,
        redetect_threshold: float = 0.8,
        slack: float = 0.08,
        loss_checks: int = 2,
        memory_size: int = 32,
        max_side_px: int = 96,
        overlap_iou: float = 0.3,
        reinit_frames: int = 30,
        buffer_frames: int = 90,
        catchup_steps: int = 6,
    ) -> None:
        """Args:
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region).
        redetect: re-detection level (tracker, operator, auto).
        tracker: BoxTracker kind.
        tau_frames: frames between memory checks.
        loss_threshold: a memory check below this cosine similarity fails verification.
        loss_checks: this many failed checks in a row declare loss (operator and auto levels).
        redetect_threshold: auto level: least similarity of a re-detection to the memory (stricter than
            the detector's own threshold: look-alikes score 0.55-0.86 on our scenes, the object 0.95+).
        slack: both thresholds also rise to (median similarity of the passed checks) - slack: an object
            that matched its memory at 0.98 must come back above 0.90, and drops below it count as drift.
        memory_size: descriptors kept in the memory.
        max_side_px: BoxTracker's target size bound, px.
        overlap_iou: IoU above which the running tracker's fresher box wins over a late result's box.
        reinit_frames: tracker level: lost frames before re-initialising from the last good box.
        buffer_frames: recent frames kept for the worker's catch-up.
        catchup_steps: most tracker steps the worker spends catching up on buffered frames per round.
        """
        self.detector = detector
        self.level = RedetectLevel(redetect)
        self.tracker_kind = tracker
        self.max_side_px = int(max_side_px)
        self.loss_threshold = float(loss_threshold)
        self.redetect_threshold = float(redetect_threshold)
        self.slack = float(slack)
        self._history: deque[float] = deque(maxlen=20)
        self.loss_checks = max(1, int(loss_checks))
        self.overlap_iou = float(overlap_iou)
        self.reinit_frames = max(1, int(reinit_frames))
        self.catchup_steps = max(1, int(catchup_steps))
        BoxTracker(tracker, max_side_px=max_side_px)  # validates the kind now, in the caller's thread
        self.memory = DescriptorMemory(tau_frames, max(2, memory_size))
        self._lock = threading.Lock()
        self._pending: list[Query] | None = None
        self._clear_pending = False
        self._generation = 0
        self._recent: deque[Frame] = deque(maxlen=max(2, buffer_frames))
        self._recent_lock = threading.Lock()
        self._tracker: BoxTracker | None = None
        self._state = TrackStatus.IDLE
        self._box: Box | None = None
        self._last_good: Box | None = None
        self._score: float | None = None
        self._fails = 0
        self._lost_frames = 0
        self._redetections = 0
        self._worker_ms = 0.0
        self._error: str | None = None
        self._adopted = False
        self._worker = _Worker(self._run_job)

    # ---- public -------------------------------------------------------------------------------------

    @property
    def state(self) -> TrackStatus:
        return self._state

    @property
    def error(self) -> str | None:
        """The last worker error (one line), None when the last job succeeded."""
        return self._error

    @property
    def redetections(self) -> int:
        return self._redetections

    def set_queries(self, queries: list[Query]) -> None:
        """Track what `queries` show, from the next frame on (any state; replaces the current target)."""
        if not queries:
            raise ValueError("set_queries needs at least one query")
        with self._lock:
            self._pending = list(queries)
            self._clear_pending = False

    def clear(self) -> None:
        """Stop tracking; back to IDLE on the next frame."""
        with self._lock:
            self._pending = None
            self._clear_pending = True

    def close(self) -> None:
        """Stop the worker thread (waits up to 30 s for a running model call to end)."""
        self._worker.stop()

    def wait_worker(self, timeout_s: float = 60.0) -> bool:
        """Block until the worker has no job (offline use and tests only; never the live fast path).

        Returns:
            True when idle, False on timeout. Finished results are applied by the next `update`.
        """
        return self._worker.wait_idle(timeout_s)

    def __enter__(self) -> TrackSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, frame: Frame) -> TrackState:
        """The fast path: one frame in, one TrackState out. Never waits for the worker."""
        t0 = time.perf_counter()
        with self._recent_lock:
            self._recent.append(frame)
        if self._state == TrackStatus.LOST and self.level == RedetectLevel.AUTO and len(self.memory):
            self._state = TrackStatus.REDETECTING
        self._adopted = False
        mask = self._apply_results(frame)
        self._take_commands(frame)
        live = self._state in (TrackStatus.TRACKING, TrackStatus.LOST) and self._tracker is not None
        if live and not self._adopted:
            self._step_tracker(frame)
        self._schedule(frame)
        tracking = self._state == TrackStatus.TRACKING
        return TrackState(
            frame=frame.index,
            t=frame.t,
            state=self._state,
            box=self._box if tracking else None,
            mask=mask if tracking else None,
            score=self._score if tracking else None,
            latency_ms={"track": (time.perf_counter() - t0) * 1e3, "worker": self._worker_ms},
            redetections=self._redetections,
        )

    # ---- fast path ----------------------------------------------------------------------------------

    def _take_commands(self, frame: Frame) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            clear, self._clear_pending = self._clear_pending, False
        if clear:
            self._reset_target(TrackStatus.IDLE)
        if pending is not None:
            self._reset_target(TrackStatus.ACQUIRING)
            self._worker.submit(_Job("acquire", self._generation, frame, queries=pending))

    def _reset_target(self, state: TrackStatus) -> None:
        self._generation += 1
        self._state = state
        self._tracker = None
        self._box = self._last_good = None
        self._score = None
        self._fails = self._lost_frames = 0
        if state in (TrackStatus.IDLE, TrackStatus.ACQUIRING):
            self.memory.reset()
            self._history.clear()

    def _step_tracker(self, frame: Frame) -> None:
        assert self._tracker is not None
        ok, box = self._tracker.update(frame.image)
        if ok:
            if self._state == TrackStatus.LOST:  # tracker level: the tracker found it again
                self._redetections += 1
            self._state, self._box, self._last_good, self._lost_frames = TrackStatus.TRACKING, box, box, 0
            return
        self._box = None
        if self.level == RedetectLevel.TRACKER:
            self._state = TrackStatus.LOST
            self._lost_frames += 1
            if self._lost_frames % self.reinit_frames == 0 and self._last_good is not None:
                self._tracker.init(frame.image, self._last_good)
            return
        self._declare_lost()

    def _declare_lost(self) -> None:
        """Operator and auto levels: drop the tracker; auto starts searching on the next frame."""
        self._generation += 1
        self._tracker = None
        self._box = None
        self._score = None
        self._fails = 0
        self._state = TrackStatus.LOST

    def _schedule(self, frame: Frame) -> None:
        gen = self._generation
        if self._state == TrackStatus.TRACKING and self._box is not None and self.memory.due(frame.index):
            if self._worker.idle:
                self.memory.mark(frame.index)
                self._worker.submit(_Job("check", gen, frame, box=self._box))
        elif self._state == TrackStatus.REDETECTING and self._worker.idle:
            accept = self._adaptive(self.redetect_threshold)
            self._worker.submit(_Job("redetect", gen, frame, query_vec=self.memory.query(), accept=accept))

    def _adaptive(self, floor: float) -> float:
        """`floor`, raised to (median similarity of the passed checks - slack) once there are 3 of them."""
        if len(self._history) < 3:
            return floor
        return max(floor, float(np.median(self._history)) - self.slack)

    def _apply_results(self, frame: Frame) -> Mask | None:
        mask = None
        while self._worker.results:
            r = self._worker.results.popleft()
            self._worker_ms = r.worker_ms
            if r.generation != self._generation:
                continue  # computed for a target or a search that no longer exists
            if r.error is not None:
                self._on_error(r)
                continue
            self._error = None
            if r.kind == "check":
                self._on_check(r)
            elif r.tracker is not None:
                mask = self._adopt(r, frame) or mask
            elif r.kind == "acquire":
                self._state = TrackStatus.IDLE
                self._error = "acquisition found no object for the query"
        return mask

    def _on_error(self, r: _Result) -> None:
        self._error = r.error
        log.error("tracking worker: %s", r.error)
        if r.kind == "acquire":
            self._reset_target(TrackStatus.IDLE)

    def _on_check(self, r: _Result) -> None:
        if self._state != TrackStatus.TRACKING or r.descriptor is None or not len(self.memory):
            return
        # Similarity is computed here, not in the worker: the memory belongs to the fast path's thread.
        score = self._score = self.memory.similarity(r.descriptor)
        if score >= self._adaptive(self.loss_threshold):
            self._fails = 0
            self.memory.add(r.descriptor)
            self._history.append(score)
            return
        self._fails += 1
        if self.level != RedetectLevel.TRACKER and self._fails >= self.loss_checks:
            log.info("verification failed %d times (similarity %.2f): lost", self._fails, score)
            self._declare_lost()

    def _adopt(self, r: _Result, frame: Frame) -> Mask | None:
        """Take over a caught-up tracker from an acquisition or re-detection."""
        assert r.tracker is not None
        assert r.box is not None
        if r.kind == "acquire":
            self.memory.reset(r.original)
            for extra in [*r.extras, r.descriptor]:
                if extra is not None:
                    self.memory.add(extra)
        new = r.tracker
        ok, box = new.update(frame.image) if r.tracked_to < frame.index else (True, new.box)
        if not ok and r.kind == "acquire":  # catch-up failed: start from the (older) result box here
            new = BoxTracker(self.tracker_kind, max_side_px=self.max_side_px)
            new.init(frame.image, r.box)
            ok, box = True, new.box
        if self._tracker is not None and self._box is not None and iou(self._box, box) >= self.overlap_iou:
            return None  # the running tracker is fresher and on the same object
        if not ok or box is None:
            return None  # lost during catch-up: auto keeps searching on fresh frames
        self._adopted = True
        if self._state in (TrackStatus.LOST, TrackStatus.REDETECTING):
            self._redetections += 1
        self._generation += 1  # results of the search that found it are done
        self._tracker, self._box, self._last_good = new, box, box
        self._state, self._score, self._fails = TrackStatus.TRACKING, r.score, 0
        self.memory.mark(frame.index)
        return r.mask

    # ---- worker -------------------------------------------------------------------------------------

    def _run_job(self, job: _Job) -> _Result:
        if job.kind == "check":
            assert job.box is not None
            enc = self.detector.describe_region(job.frame, job.box)
            return _Result(
                "check", job.generation, job.frame.index, 0.0, mask=enc.mask, descriptor=enc.descriptor
            )
        if job.kind == "acquire":
            return self._acquire(job)
        assert job.query_vec is not None
        found = self.detector.detect(job.frame, job.query_vec[None, :])
        found = [d for d in found if d.score >= job.accept]
        if not found:
            return _Result("redetect", job.generation, job.frame.index, 0.0)
        best = found[0]
        tracker, done = self._catch_up(job.frame, best.box)
        return _Result(
            "redetect",
            job.generation,
            job.frame.index,
            0.0,
            box=best.box,
            mask=best.mask,
            score=best.score,
            tracker=tracker,
            tracked_to=done,
        )

    def _acquire(self, job: _Job) -> _Result:
        """Encode the queries on the job's frame; the first click/box gives the region, else detection."""
        encodings = [self.detector.encode(job.frame, q) for q in job.queries]
        located = [(i, e) for i, e in enumerate(encodings) if e.box is not None]
        if located:
            chosen, enc = located[0]
            box, mask, score, original, region = enc.box, enc.mask, 1.0, enc.descriptor, None
        else:
            descs = np.stack([e.descriptor for e in encodings])
            found = self.detector.detect(job.frame, descs)
            if not found:
                return _Result("acquire", job.generation, job.frame.index, 0.0)
            best = found[0]
            chosen, box, mask, score = best.query_index, best.box, best.mask, best.score
            original = encodings[chosen].descriptor
            region = self.detector.describe_region(job.frame, best.box).descriptor
        extras = [e.descriptor for i, e in enumerate(encodings) if i != chosen]
        tracker, done = self._catch_up(job.frame, box)
        return _Result(
            "acquire",
            job.generation,
            job.frame.index,
            0.0,
            box=box,
            mask=mask,
            score=score,
            descriptor=region,
            original=original,
            extras=extras,
            tracker=tracker,
            tracked_to=done,
        )

    def _catch_up(self, frame: Frame, box: Box) -> tuple[BoxTracker, int]:
        """A tracker started on `frame` at `box`, stepped through the frames buffered since.

        Returns:
            (tracker, index of the last frame it saw); catching up stops at the first failed step.
        """
        tracker = BoxTracker(self.tracker_kind, max_side_px=self.max_side_px)
        tracker.init(frame.image, box)
        done, budget = frame.index, 2 * self.catchup_steps
        while budget > 0:  # frames keep arriving while catching up; the fast path makes the last step
            with self._recent_lock:
                newer = [f for f in self._recent if f.index > done]
            if len(newer) <= 2:
                break
            stride = max(1, -(-len(newer) // self.catchup_steps))
            steps = newer[stride - 1 :: stride][:budget]
            budget -= len(steps)
            for f in steps:
                ok, _ = tracker.update(f.image)
                if not ok:
                    return tracker, f.index
                done = f.index
        return tracker, done
