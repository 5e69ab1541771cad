"""TrackSession: the two-rate tracking state machine (idle -> acquiring -> tracking -> lost -> redetecting).

Fast path: `update(frame)` runs the box tracker on every frame, applies whatever the worker has finished
and returns a TrackState; it never waits for the worker. Slow path: ONE worker thread with a single-slot
job queue (server.pipeline.worker: a new job replaces a pending one; never a backlog) runs the models:
acquisition (encode the queries on the first frame after `set_queries`), memory checks (pool the DINO
features in the tracked box, no SAM, and compare with the box memory: verification) and searches
(detection with the memory's mean descriptor).

Two memories, each comparing like with like: `memory` holds mask-pooled descriptors (the queries' and the
acquired region's; what detection compares its SAM regions with) and drives searches; `box_memory` holds
box-pooled descriptors (Detector.describe_box: the acquired box's, then every passed check's) and is what
a check is compared with.

Re-detection levels:
- tracker: only the tracker. On tracker failure the state is LOST and no box is reported; the tracker keeps
  being updated every frame and the state returns to TRACKING when it reports success again; after
  `reinit_frames` lost frames it is re-initialised from its last good box. Memory checks still run and give
  the score, but a low similarity never declares loss.
- operator: on loss (tracker failure or failed verification) the state is LOST until new queries arrive.
- auto: a tracker failure with the anchor appearance known first looks for the anchor beside the last
  good box (quickfind.refind_near, NCC only, on the fast path) and restarts the tracker there, verified by
  the next check as after a search. Otherwise, on loss the state is LOST for that frame, then
  REDETECTING: searches run on fresh frames until the object is found, then the tracker is re-initialised.
  Once a check has passed, the search knows the target's appearance (the anchor: a grey crop of the first
  verified box) and five of every six passes try only server.pipeline.quickfind (DINO peaks +
  correlation, ~0.25 s); the sixth also runs SAM (~1 s, for a target that changed its look): a pass of SAM
  while the target comes back would delay finding it (a quick hit's DINO match may be QUICK_BELOW_ACCEPT
  under the search's threshold: the box is placed by correlation). A search's detection must be within
  2.5x the area of the last good box or of the acquired box (not a sliver beside an occluder).

Carrying a result computed on frame k forward to a later frame j: the worker starts a tracker on frame k
at the result's box and steps it through the frames buffered since k (at least every 2nd frame); the
fast path adopts that caught-up tracker and updates it on frame j. A tracker is never started at a stale
box: when the frames since k are not continuous (they left the buffer, or `mark_lost` came after k) or a
step fails, an acquisition learns its descriptors and SEARCHES the current frames while the state stays
ACQUIRING (at every level: it is still the operator's query being acquired, not a re-detection); a
search's result is dropped and the search goes on.

Drift (auto level): when a check's DINO similarity map to the memory peaks away from the tracked box, the
check also runs detection on its frame; when the best detection lies away from the tracked box, the
tracker is re-centred there (caught up as above). With the anchor appearance known, a check whose box no
longer correlates with it while quickfind places it clearly elsewhere re-centres there too (DINO alone
cannot tell a small target from look-alike ground; its grey appearance can).
A small target on textured ground is easily dropped by the box tracker, which then "tracks" the ground.

Verification: a check's score is the lower of its box descriptor's similarity to the box memory and
Detector.match_in_box of the box to the memory's query (the latter is what catches a wrong lock: the box
memory starts from the acquired box itself). The first memory check runs as soon as the worker is free
after a tracker is adopted, and one failed first check is enough: a wrong lock from the acquisition's own
result goes back to searching (ACQUIRING, with the box memory emptied), a wrong lock from a search is a
loss (LOST, then REDETECTING at the auto level). Later checks follow every tau frames (back to back after
a failed one) and need `loss_checks` fails in a row, or one that is `hard_drop` below the threshold (the
tracker slid onto an occluder or the ground).

`mark_lost(reason)` (any thread; e.g. the video source reconnected) drops the track on the next frame:
auto -> LOST then REDETECTING, operator -> LOST, tracker -> LOST with the tracker re-initialised from its
last good box; results computed on frames before it are stale.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from server.pipeline.jobs import run_job
from server.pipeline.memory import DescriptorMemory
from server.pipeline.quickfind import refind_near
from server.pipeline.track import BoxTracker
from server.pipeline.types import Box, Frame, Mask, Query, RedetectLevel, Template, TrackState, TrackStatus
from server.pipeline.worker import FrameBuffer, Job, Result, Worker

log = logging.getLogger(__name__)
SEARCH_BELOW_CHECKS = 0.05  # a search accepts down to the median of the passed checks minus this
FULL_SEARCH_EVERY = 6  # with a known appearance, every 6th search pass also runs SAM (quickfind)
# A template query's search before the target's own checks say better (fewer than 3 passed): the sim's
# ground robot scores 0.72-0.79 against a template's memory, the best elsewhere 0.51-0.69 (gcs.log of a
# turtle template run whose acquisition went stale: 40 passes in a row refused it at 0.8).
TEMPLATE_SEARCH_ACCEPT = 0.7
# A quick hit (the anchor placed by correlation, server.pipeline.quickfind) needs a DINO match this much
# under the search's threshold, never under the loss threshold. In a turtle template run (gcs.log, DEBUG)
# the placed robot matched 0.67-0.76 against thresholds 0.72-0.76 and was refused for 1-2 s after each
# occlusion; the best placement on grass matched 0.59.
QUICK_BELOW_ACCEPT = 0.06


class TrackSession:
    """Tracks one object through a frame stream with a detector on a worker thread.

    Thread-safety: `update` is called from one thread (the frame loop); `set_queries`, `clear`,
    `mark_lost` and the read-only properties may be called from any thread.
    """

    def __init__(
        self,
        detector: Any,
        *,
        redetect: RedetectLevel | str = RedetectLevel.AUTO,
        tracker: str = "csrt",
        tau_frames: int = 10,
        loss_threshold: float = 0.6,
        redetect_threshold: float = 0.8,
        slack: float = 0.25,
        hard_drop: float = 0.2,
        loss_checks: int = 2,
        memory_size: int = 32,
        max_side_px: int | None = None,
        reinit_frames: int = 30,
        buffer_frames: int = 90,
        catchup_steps: int = 6,
    ) -> None:
        """Args:
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region, describe_box,
            peak_elsewhere).
        redetect: re-detection level (tracker, operator, auto).
        tracker: BoxTracker kind.
        tau_frames: frames between memory checks.
        loss_threshold: a memory check below this cosine similarity fails verification.
        redetect_threshold: least similarity of a search's detection to the memory (stricter than the
            detector's own threshold: with block-9 DINO features the object scores 0.82-0.97 on the
            simulator's scenes, other things 0.4-0.76, identical-looking cups 0.84-0.85).
        slack: both thresholds also rise to (median similarity of the passed checks) - slack: an object
            whose checks ran at a median 0.87 must stay above 0.62, and drops below it count as drift
            (offline its checks scored 0.77-0.96, live on the e2e test's AprilTag down to 0.70 while the
            box still overlapped it by IoU 0.6-0.74; a box of grass scores <= 0.46).
        hard_drop: a check this far below the (adaptive) loss threshold declares loss at once: it is not
            the object (sim measurements, block-9 features: the target 0.77-0.96; a box of grass beside
            it <= 0.46).
        loss_checks: this many failed checks in a row declare loss (operator and auto levels).
        memory_size: descriptors kept in the memory.
        max_side_px: BoxTracker's target size bound, px (None: the tracker kind's default).
        reinit_frames: tracker level: lost frames before re-initialising from the last good box.
        buffer_frames: recent frames kept for the worker's catch-up.
        catchup_steps: steps a catch-up round aims to cover the buffered frames in (worker.catch_up).
        """
        self.detector = detector
        self.level = RedetectLevel(redetect)
        self.tracker_kind = tracker
        self.max_side_px = None if max_side_px is None else int(max_side_px)
        self.loss_threshold = float(loss_threshold)
        self.redetect_threshold = float(redetect_threshold)
        self.slack = float(slack)
        self.hard_drop = float(hard_drop)
        self.loss_checks = max(1, int(loss_checks))
        self.reinit_frames = max(1, int(reinit_frames))
        self.catchup_steps = max(1, int(catchup_steps))
        BoxTracker(tracker, max_side_px=max_side_px)  # validates the kind now, in the caller's thread
        self.memory = DescriptorMemory(tau_frames, max(2, memory_size))
        self.box_memory = DescriptorMemory(tau_frames, max(2, memory_size))
        self._history: list[float] = []
        self._lock = threading.Lock()
        self._pending: list[Query] | None = None
        self._clear_pending = False
        self._lost_reason: str | None = None
        self._generation = 0
        self._frames = FrameBuffer(buffer_frames)
        self._tracker: BoxTracker | None = None
        self._state = TrackStatus.IDLE
        self._box: Box | None = None
        self._last_good: Box | None = None
        self._appearance: np.ndarray | None = None  # anchor: grey crop of the first box a check passed
        self._by_template = False  # the current queries include a template (see _search_accept)
        self._acquired_box: Box | None = None  # where the acquisition found it (a search's size reference)
        self._search_passes = 0
        self._score: float | None = None
        self._fails = self._lost_frames = self._redetections = 0
        self._searching = False  # ACQUIRING: the acquisition's box was stale; searching current frames
        self._unverified: str | None = None  # "acquire" | "search" until the adopted track's first check
        self._worker_ms = 0.0
        self._error: str | None = None
        self._adopted = False
        self._worker = Worker(self._run_job)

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

    def mark_lost(self, reason: str) -> None:
        """Drop the current track on the next frame (any thread), e.g. after a break in the video.

        Args:
            reason: why, one line (logged).
        """
        with self._lock:
            self._lost_reason = str(reason)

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
        self._frames.append(frame)
        if self._state == TrackStatus.LOST and self.level == RedetectLevel.AUTO and len(self.memory):
            self._state = TrackStatus.REDETECTING
        self._adopted = False
        self._take_lost(frame)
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
            error=self._error,
        )

    # ---- fast path: commands ------------------------------------------------------------------------

    def _take_commands(self, frame: Frame) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            clear, self._clear_pending = self._clear_pending, False
        if clear:
            self._reset_target(TrackStatus.IDLE)
        if pending is not None:
            self._reset_target(TrackStatus.ACQUIRING)
            self._by_template = any(isinstance(q, Template) for q in pending)
            self._worker.submit(Job("acquire", self._generation, frame, queries=pending))

    def _take_lost(self, frame: Frame) -> None:
        with self._lock:
            reason, self._lost_reason = self._lost_reason, None
        if reason is None:
            return
        self._frames.mark_break(frame.index)  # nothing computed before this frame carries over
        if self._state in (TrackStatus.IDLE, TrackStatus.ACQUIRING):
            return  # an acquisition in flight now finds its box stale and searches
        log.info("track dropped at frame %d: %s", frame.index, reason)
        if self.level != RedetectLevel.TRACKER:
            self._declare_lost()
            return
        if self._tracker is not None and self._last_good is not None:
            self._tracker.init(frame.image, self._last_good)
            self._adopted = True  # no step on the frame it was initialised on
        self._state, self._box, self._lost_frames, self._unverified = TrackStatus.LOST, None, 0, None

    def _reset_target(self, state: TrackStatus) -> None:
        self._generation += 1
        self._state = state
        self._tracker = None
        self._box = self._last_good = None
        self._score = None
        self._fails = self._lost_frames = 0
        self._searching, self._unverified = False, None
        if state in (TrackStatus.IDLE, TrackStatus.ACQUIRING):
            self._appearance = self._acquired_box = None
            self.memory.reset()
            self.box_memory.reset()
            self._history.clear()

    def _declare_lost(self) -> None:
        """Operator and auto levels: drop the tracker; auto starts searching on the next frame."""
        self._generation += 1
        self._tracker = None
        self._box = None
        self._score = None
        self._fails = 0
        self._unverified = None
        self._state = TrackStatus.LOST

    def _back_to_search(self) -> None:
        """The acquisition's lock was wrong or stale: keep its descriptors, search while ACQUIRING."""
        self._generation += 1
        self._tracker = None
        self._box = self._score = None
        self._fails = 0
        self._unverified = None
        self._state, self._searching = TrackStatus.ACQUIRING, True
        self.box_memory.reset()  # it began at the wrong box; the next passed check starts it again
        self._appearance = None

    # ---- fast path: tracker and scheduling ----------------------------------------------------------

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
        why = getattr(self._tracker, "failure", None) or "no reason given"
        if self._refind(frame, why):
            return
        log.info("tracker lost the target at frame %d: %s", frame.index, why)
        self._declare_lost()

    def _refind(self, frame: Frame, why: str) -> bool:
        """Auto level, after a tracker failure: the anchor found beside the last good box restarts the
        tracker there (CSRT drops the sim's 35 px robot while the image moves 7-10 px a frame; without this
        each drop was a loss and a search). The next check verifies it, as after a search.

        Returns:
            True when the tracker was restarted (state stays TRACKING).
        """
        assert self._tracker is not None  # called from _step_tracker
        if self.level != RedetectLevel.AUTO or self._appearance is None or self._last_good is None:
            return False
        hit = refind_near(frame.image, self._last_good, self._appearance)
        if hit is None:
            return False
        ncc, box = hit
        log.debug(
            "tracker failed at frame %d (%s); anchor re-found beside it (ncc %.2f)", frame.index, why, ncc
        )
        self._tracker.init(frame.image, box)
        self._box = self._last_good = box
        self._unverified = self._unverified or "search"
        return True

    def _schedule(self, frame: Frame) -> None:
        if not self._worker.idle:
            return
        gen = self._generation
        if self._state == TrackStatus.TRACKING and self._box is not None:
            if self._unverified or self._fails or self.memory.due(frame.index):
                self.memory.mark(frame.index)
                job = Job("check", gen, frame, box=self._box, query_vec=self.memory.query(),
                          appearance=self._appearance)  # fmt: skip
                # auto: also look for it elsewhere: re-centre a drifted tracker
                job.drift, job.accept = (
                    self.level == RedetectLevel.AUTO,
                    self._adaptive(self.redetect_threshold),
                )
                self._worker.submit(job)
        elif self._state == TrackStatus.REDETECTING or (
            self._state == TrackStatus.ACQUIRING and self._searching
        ):
            accept = self._search_accept()
            refs = tuple(
                (b.x1 - b.x0, b.y1 - b.y0) for b in (self._last_good, self._acquired_box) if b is not None
            )
            # with an appearance, five quick passes (~0.25 s) for each full one (SAM, ~1 s)
            self._search_passes += 1
            full = self._appearance is None or self._search_passes % FULL_SEARCH_EVERY == 0
            job = Job("search", gen, frame, query_vec=self.memory.query(), accept=accept, size_refs=refs,
                      quick_accept=min(accept, max(self.loss_threshold, accept - QUICK_BELOW_ACCEPT)),
                      appearance=self._appearance, full=full)  # fmt: skip
            self._worker.submit(job)

    def _search_accept(self) -> float:
        """A search's threshold: the adaptive re-detection one, but never above what the target's own checks
        reached (their median - SEARCH_BELOW_CHECKS, not under the loss threshold). A template query
        scores the live target lower than a box or click taken from the video (turtle template runs: checks
        0.61-0.82), and a fixed 0.8 then makes the target impossible to find again after an occlusion.
        Before 3 checks have passed, a template query's search accepts at TEMPLATE_SEARCH_ACCEPT."""
        accept = self._adaptive(self.redetect_threshold)
        if len(self._history) < 3:
            return (
                min(accept, max(self.loss_threshold, TEMPLATE_SEARCH_ACCEPT)) if self._by_template else accept
            )
        reach = float(np.median(self._history[-20:])) - SEARCH_BELOW_CHECKS
        return min(accept, max(self.loss_threshold, reach))

    def _adaptive(self, floor: float) -> float:
        """`floor`, raised to (median similarity of the passed checks - slack) once there are 3 of them."""
        if len(self._history) < 3:
            return floor
        return max(floor, float(np.median(self._history[-20:])) - self.slack)

    # ---- fast path: results -------------------------------------------------------------------------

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
                adopted = self._on_check(r, frame)
            elif r.kind == "acquire":
                adopted = self._on_acquired(r, frame)
            else:  # a search: adopt what it found, else it searches again
                adopted = r.box is not None and r.tracker is not None and self._adopt(r, frame)
            mask = r.mask if adopted and r.mask is not None else mask
        return mask

    def _on_error(self, r: Result) -> None:
        self._error = r.error
        log.error("tracking worker: %s", r.error)
        if r.kind == "acquire":
            self._reset_target(TrackStatus.IDLE)

    def _on_acquired(self, r: Result, frame: Frame) -> bool:
        if r.box is None:
            self._state = TrackStatus.IDLE
            self._error = "acquisition found no object for the query"
            return False
        self.memory.reset(r.original)
        for extra in [*r.extras, r.descriptor]:
            if extra is not None:
                self.memory.add(extra)
        self.box_memory.reset(r.box_descriptor)
        self._acquired_box = r.box
        if r.tracker is None:
            log.info(
                "acquisition result of frame %d is stale at frame %d: searching", r.frame_index, frame.index
            )
            self._searching, self._last_good = True, r.box  # the search's size reference
            return False
        return self._adopt(r, frame)

    def _adopt(self, r: Result, frame: Frame) -> bool:
        """Take over a caught-up tracker (acquisition, search, check correction); never one across a gap.

        Returns:
            True when adopted.
        """
        assert r.tracker is not None
        new, ok, box = r.tracker, True, r.tracker.box
        if r.tracked_to < frame.index:
            _, gap = self._frames.since(r.tracked_to)
            ok, box = (False, None) if gap else new.update(frame.image)
        if not ok or box is None:
            if self._state == TrackStatus.ACQUIRING:
                self._searching = True
            return False  # stale or lost during catch-up: search the fresh frames
        self._adopted = True
        log.info(
            "%s result of frame %d (tracked to %d) adopted at frame %d: box %s, score %.2f",
            r.kind, r.frame_index, r.tracked_to, frame.index, [round(v) for v in box.as_list()],
            r.score or 0.0,
        )  # fmt: skip
        if self._state in (TrackStatus.LOST, TrackStatus.REDETECTING):
            self._redetections += 1
        # the first check verifies it: "acquire": a wrong lock searches once more; "search": it is a loss
        self._unverified = None if r.kind == "check" else r.kind
        self._generation += 1  # results of the search that found it are done
        self._tracker, self._box, self._last_good = new, box, box
        self._state, self._score, self._fails, self._searching = TrackStatus.TRACKING, r.score, 0, False
        self.memory.mark(frame.index)
        return True

    def _on_check(self, r: Result, frame: Frame) -> bool:
        """Apply a memory check. Returns True when it re-centred the tracker on a detection."""
        if self._state != TrackStatus.TRACKING or r.descriptor is None or not len(self.memory):
            return False
        if r.tracker is not None and self._adopt(r, frame):
            log.info(
                "check of frame %d found the object away from the tracked box: re-centred", r.frame_index
            )
            return True
        score = self._check_score(r)
        if score is None:
            return False
        self._score = score
        first, self._unverified = self._unverified, None
        threshold = self._adaptive(self.loss_threshold)
        log.debug("check of frame %d: similarity %.3f (threshold %.3f)", r.frame_index, score, threshold)
        if score >= threshold:
            self._fails = 0
            if self._appearance is None:  # the anchor: the target as first verified after the query
                self._appearance = r.crop
            self.box_memory.add(r.descriptor)
            self._history.append(score)
            return False
        self._fails += 1
        if self.level == RedetectLevel.TRACKER:
            return False
        if first == "acquire":
            log.info("first check after acquisition failed (similarity %.2f): searching", score)
            self._back_to_search()
        elif first or self._fails >= self.loss_checks or score < threshold - self.hard_drop:
            log.info("verification failed %d times (similarity %.2f): lost", self._fails, score)
            self._declare_lost()
        return False

    def _check_score(self, r: Result) -> float | None:
        """A check's similarity: the lower of its box descriptor's to the box memory and its match_in_box.

        Computed here, not in the worker: the memories belong to the fast path's thread. An empty box
        memory (its acquired box was a wrong lock) takes match_in_box alone. None: nothing to score.
        """
        scores = [r.score] if r.score is not None else []
        if len(self.box_memory):
            scores.append(self.box_memory.similarity(r.descriptor))
        return min(scores) if scores else None

    # ---- worker thread ------------------------------------------------------------------------------

    def _run_job(self, job: Job) -> Result:
        def new_tracker() -> BoxTracker:
            return BoxTracker(self.tracker_kind, max_side_px=self.max_side_px)

        return run_job(job, self.detector, self._frames, new_tracker, self.catchup_steps)
