"""The half of TrackSession's fast path that takes the operator's commands: new queries, clears, breaks.

A mixin of server.pipeline.session.TrackSession (it uses that class's state and its `_transition`,
`_reset_target`, `_start_tracker`, `_lose`); split out only to keep each file readable. Runs on the fast
path's thread.
"""

from __future__ import annotations

import logging

from server.pipeline.policy import Phase
from server.pipeline.quickfind import appearance_crop
from server.pipeline.session_state import SessionState
from server.pipeline.track import BoxTracker
from server.pipeline.types import Box, Frame, RedetectLevel
from server.pipeline.worker import Job, catch_up

log = logging.getLogger("server.pipeline.session")

CARRY_MAX_FRAMES = 30
"""A box drawn this many frames back or fewer (the page's picture lags the camera by a few frames) is carried
to now on the fast path; from further back the acquisition's catch-up carries it on the worker, so the fast
path never holds for more than ~15 tracker steps."""


class QueriesMixin(SessionState):
    """Starts, clears and drops targets (see the module docstring)."""

    def _take_commands(self, frame: Frame) -> None:
        with self._lock:
            pending, self._pending, at = self._pending, None, self._pending_at
            clear, self._clear_pending = self._clear_pending, False
        if clear:
            self._reset_target()
            self._transition(Phase.IDLE, "target cleared", frame)
        if pending is None:
            return
        self._reset_target()
        first, given = pending[0], self._given_on(at, frame)
        job = Job("acquire", self._generation, given, queries=pending, max_area_px=self._max_area(frame),
                  geometry=self._geometry)  # fmt: skip
        if isinstance(first, Box):  # the operator's box is the target on the frame it was drawn on
            box = first.clipped(frame.width, frame.height)
            self._acquired_box, self._appearance = box, appearance_crop(given.image, box)  # the anchor
            self._lock_evidence, job.box = "operator", box
            lag = frame.index - given.index
            why = f"box drawn on frame {given.index}, {lag} frames ago" if lag else "box query"
            tracker = self._carry(given, box, frame) if lag <= CARRY_MAX_FRAMES else None
            if tracker is None:  # too far back, a break or a tracker failure: the acquisition carries it
                self._transition(Phase.ACQUIRING, f"{why}: tracked forward from there", frame)
            else:
                assert tracker.box is not None  # _carry returns only a tracker that holds a box
                self._start_tracker(frame, tracker.box, tracker)
                self._confidence, job.catch_up = 1.0, False
                done = "tracked forward to now" if lag else "tracking from the frame it was drawn on"
                self._transition(Phase.CONFIRMING, f"{why}: {done}", frame)
        else:
            self._transition(Phase.ACQUIRING, f"{type(first).__name__.lower()} query", frame)
        self._worker.submit(job)

    def _carry(self, given: Frame, box: Box, frame: Frame) -> BoxTracker | None:
        """A tracker started at `box` on the buffered frame `given` (this frame or an older one) and stepped
        to this one, on the fast path: the operator's box is tracked at once, not after the models. It
        holds the fast path for one tracker step per one or two frames of the backlog (at most
        CARRY_MAX_FRAMES). None when the buffer breaks or the tracker fails."""
        tracker, _ = catch_up(self._new_tracker(), given, box, self._frames, self.catchup_steps, leave=0)
        return tracker if tracker is not None and tracker.box is not None else None

    def _given_on(self, at: int | None, frame: Frame) -> Frame:
        """The buffered frame a query was given on, or `frame` (none given, it is this one, or it can no
        longer be reached continuously: then the query applies to the present frame)."""
        if at is None or at >= frame.index:
            return frame
        given = self._frames.at(at)
        if given is None:
            log.info("query given on frame %d, no longer buffered: applied on frame %d", at, frame.index)
            return frame
        return given

    def _take_lost(self, frame: Frame) -> None:
        with self._lock:
            reason, self._lost_reason = self._lost_reason, None
        if reason is None:
            return
        self._frames.mark_break(frame.index)  # nothing computed before this frame carries over
        if self._phase in (Phase.IDLE, Phase.ACQUIRING, Phase.ACQUIRE_SEARCH):
            return  # an acquisition in flight now finds its box stale and searches
        if self._phase == Phase.CONFIRMING and not len(self.memory):
            self._await_acquisition(f"track dropped before the descriptors came: {reason}", frame)
            return
        if self.level != RedetectLevel.TRACKER:
            self._lose(f"track dropped: {reason}", frame)
            return
        if self._tracker is not None and self._last_good is not None:
            self._start_tracker(frame, self._last_good)
        self._box, self._lost_frames = None, 0
        self._transition(Phase.LOST, f"track dropped: {reason}", frame)

    def _await_acquisition(self, reason: str, frame: Frame) -> None:
        """A box query's tracker failed before its descriptors came: drop it, keep the acquisition in flight
        (same generation), which then searches the fresh frames."""
        self._tracker, self._box = None, None
        self._transition(Phase.ACQUIRING, reason, frame)
