"""The mission's vision thread: frame source -> TrackSession -> (servo command, video frame, record).

Runs on its own thread so the tracker's fast path never waits on the event loop; it hands results to the
loop through callbacks that must be thread-safe. The slow path (models) lives on the session's worker.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from server.pipeline.errors import PipelineError
from server.pipeline.source import FrameSource, SourceStats
from server.pipeline.types import Frame, Query, TrackState, TrackStatus

log = logging.getLogger(__name__)

SourceFactory = Callable[[], FrameSource]
SessionFactory = Callable[[], Any]  # -> TrackSession (built on this thread: model loading is slow)


@dataclass(frozen=True)
class VisionOutput:
    """What one processed frame yields.

    Attributes:
        frame: the frame (HxWx3 uint8 RGB).
        track: the session's state for it (None while models load or failed).
        wall_time: time.time() when the frame was received, s.
        outline: the object's mask outline as [[x, y], ...] pixels (the newest, shifted with the box).
    """

    frame: Frame
    track: TrackState | None
    wall_time: float
    outline: list[list[int]] | None


def mask_outline(mask: np.ndarray, max_points: int = 80) -> list[list[int]] | None:
    """Largest external contour of an HxW bool mask, simplified, as [[x, y], ...] pixels."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea)
    eps = 0.5
    while len(c) > max_points:
        c = cv2.approxPolyDP(c, eps, True)
        eps *= 1.6
    return c.reshape(-1, 2).astype(int).tolist()


class VisionLoop:
    """Owns the frame source and the tracking session on one thread.

    Args:
        source_factory: opens the frame source (retried every `retry_s` when it raises).
        session_factory: builds the TrackSession (called once, on this thread).
        on_output: called with each VisionOutput, on this thread (must be cheap and thread-safe).
        retry_s: seconds between attempts to open the source.
        gap_s: a break in the video longer than this (s) drops the track (`session.mark_lost`): after a
            reconnect the old track must not carry on in the new stream.
    """

    def __init__(
        self,
        source_factory: SourceFactory,
        session_factory: SessionFactory,
        on_output: Callable[[VisionOutput], None],
        *,
        retry_s: float = 2.0,
        gap_s: float = 1.0,
    ) -> None:
        self._source_factory = source_factory
        self._session_factory = session_factory
        self._on_output = on_output
        self.retry_s = retry_s
        self.gap_s = gap_s
        # the last frame's (index, received_monotonic, the source's reconnect count)
        self._prev: tuple[int, float, int] | None = None
        self.source: FrameSource | None = None
        self.session: Any = None
        self.model_error: str | None = None
        self.source_error: str | None = None
        self.models_ready = threading.Event()
        self.frame_size: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vision", daemon=True)
        self._outline: list[list[int]] | None = None
        self._outline_center: tuple[float, float] | None = None

    def start(self) -> None:
        self._thread.start()
        threading.Thread(target=self._load_session, name="vision-models", daemon=True).start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        if self.session is not None:
            self.session.close()
        if self.source is not None:
            self.source.close()

    def stats(self) -> SourceStats | None:
        return self.source.stats() if self.source is not None else None

    def set_queries(self, queries: list[Query], frame: int | None = None) -> None:
        """Hand queries to the session (applied on the next frame; given on video frame `frame`, None: the
        current one). Raises PipelineError when not ready."""
        if self.session is None:
            raise PipelineError(self.model_error or "the models are still loading: try again in a moment")
        self.session.set_queries(queries, frame)

    def clear(self) -> None:
        if self.session is not None:
            self.session.clear()
        self._outline = None

    # ---- thread bodies --------------------------------------------------------------------------------
    def _load_session(self) -> None:
        try:
            self.session = self._session_factory()
        except Exception as exc:  # a missing model must not stop the video or the flight side
            self.model_error = f"vision unavailable: {exc}"
            log.error("%s", self.model_error)
        self.models_ready.set()

    def _open_source(self) -> FrameSource | None:
        try:
            src = self._source_factory()
        except Exception as exc:
            self.source_error = str(exc)
            log.warning("video source: %s (retrying in %.0f s)", exc, self.retry_s)
            self._stop.wait(self.retry_s)
            return None
        self.source_error = None
        return src

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.source is None:
                self.source = self._open_source()
                continue
            frame = self.source.read(0.25)
            if frame is None:
                continue
            self.frame_size = (frame.width, frame.height)
            wall = time.time() - max(0.0, time.monotonic() - frame.received_monotonic)
            try:
                self._check_gap(frame)
                out = self._process(frame, wall)
            except Exception:
                log.exception("vision loop: frame %d failed", frame.index)
                continue
            self._on_output(out)

    def _check_gap(self, frame: Frame) -> None:
        """Tell the session about a break in the video (`session.mark_lost`).

        A break: the source reconnected, or it delivered (almost) nothing for more than gap_s (under 2
        frames/s across the stretch; frames this loop skipped while busy were still received and counted
        in Frame.index, so one slow update here is not a break).
        """
        stats = self.source.stats() if hasattr(self.source, "stats") else None
        reconnects = stats.reconnects if stats is not None else 0
        prev, self._prev = self._prev, (frame.index, frame.received_monotonic, reconnects)
        if prev is None or self.session is None:
            return
        dt = frame.received_monotonic - prev[1]
        reason = None
        if reconnects > prev[2]:
            reason = f"the video source reconnected ({dt:.1f} s between frames)"
        elif dt > self.gap_s and frame.index - prev[0] < 2.0 * dt:
            reason = f"no video for {dt:.1f} s"
        if reason is not None:
            log.warning("vision: %s: dropping the track", reason)
            self.session.mark_lost(reason)

    def _process(self, frame: Frame, wall: float) -> VisionOutput:
        session = self.session
        state = session.update(frame) if session is not None else None
        if state is not None and state.mask is not None:
            self._outline = mask_outline(state.mask.mask)
            self._outline_center = state.box.center if state.box else None
        if state is None or state.state not in (TrackStatus.TRACKING, TrackStatus.ACQUIRING) or not state.box:
            self._outline = None
        return VisionOutput(frame, state, wall, self._shifted_outline(state))

    def _shifted_outline(self, state: TrackState | None) -> list[list[int]] | None:
        if not self._outline or state is None or state.box is None or self._outline_center is None:
            return self._outline
        cx, cy = state.box.center
        dx, dy = cx - self._outline_center[0], cy - self._outline_center[1]
        return [[int(x + dx), int(y + dy)] for x, y in self._outline]
