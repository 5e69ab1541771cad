"""TrackSession: one target tracked through a frame stream, on two rates (docs/tracking.md).

Fast path: `update(frame)` runs the box tracker on every frame, applies whatever the worker has finished
(server.pipeline.session_results) and returns a TrackState; it never waits for the worker. Slow path:
ONE worker thread with a single-slot job queue (server.pipeline.worker) runs the models' jobs
(server.pipeline.jobs: acquisition, checks of the tracked box, searches), in their own process
(server.pipeline.model_process) or on that thread, and starts the trackers their boxes want.

The states, their transitions and every threshold are in server.pipeline.policy; this class changes phase
only through `_transition(to, reason)`, which logs the reason. Scores are calibrated per target
(server.pipeline.calibration): the reported `score` is the probability that the box holds the target.

A box query is tracked from the frame it was drawn on (CONFIRMING); a click or a template waits for its
acquisition, carried to the present by a tracker caught up through the buffered frames, or, when that is
not possible, searched for on fresh frames: a tracker is never started at a stale box.

Memories: `memory` holds mask-pooled descriptors (the queries', the acquired region's), which every box is
scored against; `box_memory` the verified target's box-pooled ones (the distractor test compares with it).

Re-detection levels: tracker (only the tracker; checks give the score, never a loss), operator (a loss
waits for new queries), auto (a tracker failure first looks for the anchor beside the last box; a loss
searches: quickfind passes, one in `full_search_every` with SAM). `mark_lost(reason)` (any thread; e.g.
the video source reconnected) drops the track on the next frame.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np

from server.pipeline.calibration import Calibration, ScoreModel
from server.pipeline.detector_like import DetectorLike
from server.pipeline.geometry import GeometryMatcher
from server.pipeline.jobs import run_job
from server.pipeline.memory import DescriptorMemory
from server.pipeline.model_process import ModelProcess
from server.pipeline.policy import SEARCHES, TRACKED, Phase, TrackPolicy, allowed, public
from server.pipeline.quickfind import refind_near
from server.pipeline.session_queries import QueriesMixin
from server.pipeline.session_results import ResultsMixin
from server.pipeline.session_settings import apply_vision, live_settings
from server.pipeline.track import BoxTracker
from server.pipeline.types import Box, Frame, Query, RedetectLevel, TrackState, TrackStatus
from server.pipeline.worker import FrameBuffer, Job, Result, Worker, caught_up

log = logging.getLogger(__name__)


class TrackSession(QueriesMixin, ResultsMixin):
    """Tracks one object through a frame stream with a detector on a worker thread.

    Thread-safety: `update` is called from one thread (the frame loop); `set_queries`, `clear`,
    `mark_lost` and the read-only properties may be called from any thread.
    """

    def __init__(
        self,
        detector: DetectorLike | ModelProcess,
        *,
        redetect: RedetectLevel | str = RedetectLevel.AUTO,
        tracker: str = "csrt",
        policy: TrackPolicy | None = None,
        memory_size: int = 32,
        max_side_px: int | None = None,
        stabilise: bool = True,
        buffer_frames: int = 180,
        catchup_steps: int = 6,
        worker_nice: int = 0,
        **policy_fields: Any,
    ) -> None:
        """Args:
        detector: a server.pipeline.detect.Detector (encode, detect, describe_region, describe_box,
            match_in_box, peaks, peak_elsewhere), run on the worker thread; or a
            server.pipeline.model_process.ModelProcess, which runs the jobs in its own process (the session
            then owns it and closes it).
        redetect: re-detection level (tracker, operator, auto).
        tracker: BoxTracker kind.
        policy: the thresholds (TrackPolicy() when None); `policy_fields` (e.g. tau_frames=5) override it.
        memory_size: descriptors kept in each memory.
        max_side_px: BoxTracker's target size bound, px (None: the tracker kind's default).
        stabilise: BoxTracker's camera-motion compensation (server.pipeline.egomotion).
        buffer_frames: recent frames kept for the worker's catch-up (180: 6 s at 30 fps, ~165 MB at 640x480;
            a model job on a machine shared with the operator's browser took 4-9 s and found 3 s gone).
        catchup_steps: steps a catch-up round aims to cover the buffered frames in (worker.catch_up).
        worker_nice: the worker thread runs this much nicer than the caller (server.pipeline.priority).
        """
        base = policy or TrackPolicy()
        self.policy = TrackPolicy(**{**base.__dict__, **policy_fields}) if policy_fields else base
        self.detector = detector
        self.level = RedetectLevel(redetect)
        self.tracker_kind = tracker
        self.max_side_px = None if max_side_px is None else int(max_side_px)
        self.stabilise = bool(stabilise)
        self.catchup_steps = max(1, int(catchup_steps))
        BoxTracker(tracker, max_side_px=max_side_px)  # validates the kind now, in the caller's thread
        self.memory = DescriptorMemory(self.policy.tau_frames, max(2, memory_size))
        self.box_memory = DescriptorMemory(self.policy.tau_frames, max(2, memory_size))
        self.scores = ScoreModel()
        self._lock = threading.Lock()
        self._pending: list[Query] | None = None
        self._pending_at: int | None = None
        self._clear_pending = False
        self._lost_reason: str | None = None
        self._generation = 0
        self._frames = FrameBuffer(buffer_frames)
        self._phase = Phase.IDLE
        self._tracker: BoxTracker | None = None
        self._tracker_at = -1  # index of the last frame the tracker saw
        self._box: Box | None = None
        self._last_good: Box | None = None
        self._acquired_box: Box | None = None  # where the target was acquired (a search's size reference)
        self._appearance: np.ndarray | None = None  # anchor: grey crop of the first box a check passed
        # What placed the box the tracker holds: "operator" (their box or click), "geometry" (a picture's
        # keypoints) or "appearance" (a DINO region alone: a guess until a check passes, see _on_check).
        self._lock_evidence = "appearance"
        # The acquired region's own similarity on its frame, when the operator or keypoints placed it: the
        # only view of the target a search can compare with before a check verifies one (unverified_accept).
        self._seed_similarity: float | None = None
        # Probability that the lock holds the target before its first check: 0.5 for the operator's region,
        # keypoints or a re-find beside the last box; calibration.search_prior for a DINO search's pick.
        self._lock_prior = 0.5
        self._confidence: float | None = None
        self._fails = self._lost_frames = self._redetections = self._search_passes = 0
        self._since = 0.0  # frame time the current phase began, s
        self._worker_ms, self._error = 0.0, None
        # template keypoints and homographies (where the jobs run; a model process has its own)
        self._geometry = GeometryMatcher()
        self._templates: tuple[Any, ...] = ()  # the template queries' keypoints, for the searches
        self._look: np.ndarray | None = None  # a template's object picture (grey): Job.look
        self._worker = Worker(self._run_job, nice=worker_nice)

    # ---- public -------------------------------------------------------------------------------------

    @property
    def state(self) -> TrackStatus:
        return public(self._phase)

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def error(self) -> str | None:
        """The last worker error (one line), None when the last job succeeded."""
        return self._error

    @property
    def redetections(self) -> int:
        return self._redetections

    def apply_vision(self, vision: Any) -> None:
        """Apply a `server.settings.VisionSettings` now (server.pipeline.session_settings.apply_vision)."""
        apply_vision(self, vision)

    def live_settings(self) -> dict[str, Any]:
        """The vision settings this session runs with now (`/api/status` track.settings)."""
        return live_settings(self)

    def calibration(self) -> Calibration:
        """The target's current score model (a snapshot)."""
        return self.scores.snapshot()

    def set_queries(self, queries: list[Query], frame_index: int | None = None) -> None:
        """Track what `queries` show (any state; replaces the current target), from the next frame on.

        Args:
            queries: the operator's queries.
            frame_index: the frame they were given on (what the operator saw): when it is still buffered,
                they are applied there and tracked forward to the present; None: the next frame.
        """
        if not queries:
            raise ValueError("set_queries needs at least one query")
        with self._lock:
            self._pending, self._pending_at = list(queries), frame_index
            self._clear_pending = False
        self._worker.cancel()  # whatever runs is for the target being replaced

    def clear(self) -> None:
        """Stop tracking; back to IDLE on the next frame."""
        with self._lock:
            self._pending = None
            self._clear_pending = True
        self._worker.cancel()

    def mark_lost(self, reason: str) -> None:
        """Drop the current track on the next frame (any thread), e.g. after a break in the video."""
        with self._lock:
            self._lost_reason = str(reason)

    def close(self) -> None:
        """Stop a model process (a running job is cancelled; terminated after 10 s) and the worker thread
        (up to 30 s more for a running model call or catch-up to end)."""
        self._worker.cancel()
        if isinstance(self.detector, ModelProcess):
            self.detector.close()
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
        if self._phase == Phase.LOST and self.level == RedetectLevel.AUTO and len(self.memory):
            self._transition(Phase.SEARCHING, "auto level: searching fresh frames", frame)
        self._take_lost(frame)
        mask = self._apply_results(frame)
        self._take_commands(frame)
        steps = self._phase in TRACKED or (self._phase == Phase.LOST and self.level == RedetectLevel.TRACKER)
        if steps and self._tracker is not None and self._tracker_at < frame.index:
            self._step_tracker(frame)
        self._schedule(frame)
        tracking = self._phase in TRACKED
        return TrackState(
            frame=frame.index, t=frame.t, state=self.state, box=self._box if tracking else None,
            mask=mask if tracking else None, score=self._confidence if tracking else None,
            latency_ms={"track": (time.perf_counter() - t0) * 1e3, "worker": self._worker_ms},
            redetections=self._redetections, error=self._error, phase=self._phase.value,
            phase_s=max(0.0, frame.t - self._since),
        )  # fmt: skip

    # ---- transitions --------------------------------------------------------------------------------

    def _transition(self, to: Phase, reason: str, frame: Frame | None = None) -> None:
        """Go to phase `to` (one of the table's transitions), logging why."""
        if not allowed(self._phase, to):  # a bug: said loudly, but it never stops the fast path
            log.error("tracking state machine: %s -> %s is not a transition (%s)", self._phase, to, reason)
        if to != self._phase:
            at = f" at frame {frame.index}" if frame is not None else ""
            log.info("track %s -> %s%s: %s", self._phase.value, to.value, at, reason)
            self._since = frame.t if frame is not None else self._since
        self._phase = to

    def _drop_tracker(self) -> None:
        self._generation += 1  # results computed for the dropped track are stale
        self._tracker, self._box, self._fails = None, None, 0

    def _reset_target(self) -> None:
        self._drop_tracker()
        self._last_good = self._acquired_box = self._appearance = self._confidence = self._look = None
        self._templates, self._lock_evidence, self._seed_similarity = (), "appearance", None
        self._lock_prior = 0.5
        self._lost_frames = self._search_passes = 0
        self.memory.reset()
        self.box_memory.reset()
        self.scores.reset()

    def _lose(self, reason: str, frame: Frame) -> None:
        """Operator and auto levels: drop the tracker; auto starts searching on the next frame."""
        self._drop_tracker()
        self._confidence = None
        self._transition(Phase.LOST, reason, frame)

    def _back_to_search(self, reason: str, frame: Frame) -> None:
        """The acquisition's lock was wrong or could not be carried: search with its descriptors."""
        self._drop_tracker()
        self._confidence = None
        self.box_memory.reset()  # it began at the wrong box; the next passed check starts it again
        if self._lock_evidence != "operator":  # the operator's own box (or click's object) stays the anchor
            self._appearance = None
        self.scores.reset()  # its samples and look-alikes were of the wrong box's surround
        self._transition(Phase.ACQUIRE_SEARCH, reason, frame)

    def _start_tracker(self, frame: Frame, box: Box, tracker: BoxTracker | None = None) -> None:
        """Track from `box` on `frame` (a new tracker unless a caught-up one is given)."""
        if tracker is None:
            tracker = self._new_tracker()
            tracker.init(frame.image, box)
        self._tracker, self._tracker_at = tracker, frame.index
        self._box = self._last_good = box
        self._fails = 0

    # ---- fast path: tracker and scheduling ----------------------------------------------------------

    def _step_tracker(self, frame: Frame) -> None:
        assert self._tracker is not None
        ok, box = self._tracker.update(frame.image)
        self._tracker_at = frame.index
        if ok:
            self._box, self._last_good, self._lost_frames = box, box, 0
            if self._phase == Phase.LOST:  # tracker level: the tracker found it again
                self._redetections += 1
                self._transition(Phase.TRACKING, "the tracker reports the target again", frame)
            return
        self._box = None
        why = getattr(self._tracker, "failure", None) or "no reason given"
        if self.level == RedetectLevel.TRACKER:
            self._lost_frames += 1
            if self._lost_frames % self.policy.reinit_frames == 0 and self._last_good is not None:
                self._tracker.init(frame.image, self._last_good)
            self._transition(Phase.LOST, f"tracker failed: {why}", frame)
        elif not self._refind(frame, why):
            if self._phase == Phase.CONFIRMING and not len(self.memory):
                self._await_acquisition(f"tracker failed before the descriptors came: {why}", frame)
            else:
                self._lose(f"tracker failed: {why}", frame)

    def _refind(self, frame: Frame, why: str) -> bool:
        """Auto level, after a tracker failure: the anchor found beside the last good box restarts the
        tracker there, to be verified by the next check as after a search. True when it was restarted."""
        if self.level != RedetectLevel.AUTO or self._appearance is None or self._last_good is None:
            return False
        hit = refind_near(frame.image, self._last_good, self._appearance, min_ncc=self.policy.refind_ncc)
        if hit is None:
            return False
        self._start_tracker(frame, hit[1])
        self._lock_prior = 0.5  # placed beside the box the tracker held: no search's winner
        if self._phase == Phase.TRACKING:
            self._transition(
                Phase.VERIFYING, f"tracker failed ({why}); anchor re-found (ncc {hit[0]:.2f})", frame
            )
        return True

    def _schedule(self, frame: Frame) -> None:
        if not self._worker.idle or not len(self.memory):
            return
        if self._phase in TRACKED and self._box is not None:
            first = self._phase != Phase.TRACKING
            if first or self._fails or self.memory.due(frame.index):
                self.memory.mark(frame.index)
                self._worker.submit(Job(
                    "check", self._generation, frame, box=self._box, hard_above=self._hard_above(),
                    # a search's pick is verified, not re-centred: failing, it goes back to the search
                    drift=self.level == RedetectLevel.AUTO and not (first and self._lock_prior < 0.5),
                    **self._candidate_tests(frame, self._lock_prior if first else 0.5),
                ))  # fmt: skip
        elif self._phase in SEARCHES:
            self._search_passes += 1
            full = self._appearance is None or self._search_passes % self.policy.full_search_every == 0
            self._worker.submit(Job(
                "search", self._generation, frame, full=full, templates=self._templates,
                geometry=self._geometry if self._templates else None,
                **self._candidate_tests(frame, self._search_prior(frame)),
            ))  # fmt: skip

    def _candidate_tests(self, frame: Frame, prior: float = 0.5) -> dict[str, Any]:
        """What a job needs to judge a candidate found away from the tracked box, as a search's or a check's
        re-centring (candidates.acceptable): the query, the calibrated accept at `prior` (Job.prior: a
        search's candidates, or a first check of a search's pick, at search_prior), sizes, look-alikes and,
        while the target has no verified view yet, that the candidate stands out of its frame."""
        refs = tuple((b.x1 - b.x0, b.y1 - b.y0) for b in (self._last_good, self._acquired_box) if b)
        cal = self.scores.snapshot()
        return {
            "query_vec": self.memory.query(),
            "accept": self.policy.unverified_accept(cal, self._seed_similarity, prior), "prior": prior,
            "appearance": self._appearance, "size_refs": refs, "look": self._look,
            "calibration": cal, "max_area_px": self._max_area(frame),
            "box_query": (self.box_memory if len(self.box_memory) else self.memory).query(),
            "size_ratio_max": self.policy.size_ratio_max,
            "stand_out": None if self.scores.n_positives else self.policy.accept_confidence,
        }  # fmt: skip

    def _hard_above(self) -> float:
        """A negative within two spreads of the target's mean similarity is a look-alike worth remembering."""
        cal = self.scores.snapshot()
        return cal.mu_pos - 2.0 * cal.sigma if cal.n_pos else math.inf

    def _max_area(self, frame: Frame) -> float:
        """A candidate's largest plausible area, px: max_frame_fraction of the frame, or the target's own."""
        own = max((b.area for b in (self._last_good, self._acquired_box) if b is not None), default=0.0)
        return max(
            self.policy.max_frame_fraction * frame.width * frame.height, self.policy.size_ratio_max * own
        )

    # ---- worker thread ------------------------------------------------------------------------------

    def _new_tracker(self) -> BoxTracker:
        return BoxTracker(self.tracker_kind, max_side_px=self.max_side_px, stabilise=self.stabilise)

    def _run_job(self, job: Job) -> Result:
        """The job on the models (here or in their process), then the tracker its box wants, here."""
        t0 = time.perf_counter()
        if isinstance(self.detector, ModelProcess):
            result = self.detector.run_job(job, self.policy)
        else:
            result = run_job(job, self.detector, self.policy)
        t1 = time.perf_counter()
        result = caught_up(result, job, self._frames, self._new_tracker, self.catchup_steps)
        t2 = time.perf_counter()
        log.debug("%s job of frame %d: models %.0f ms, catch-up %.0f ms (to frame %d)", job.kind,
                  job.frame.index, (t1 - t0) * 1e3, (t2 - t1) * 1e3, result.tracked_to)  # fmt: skip
        return result
