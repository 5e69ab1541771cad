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

from server import gc_watch
from server.pipeline.errors import PipelineError
from server.pipeline.priority import name_this_thread, raise_fast_path
from server.pipeline.source import FrameSource, SourceStats
from server.pipeline.types import Frame, Query, TrackState, TrackStatus
from server.stall_watch import StallWatch

log = logging.getLogger(__name__)

SLOW_OUTPUT_S = 0.25
"""Outputs further apart than this (s) are logged with where the time went: the offboard watchdog zeroes the
velocity on target data older than `flight.stale_after_s` (0.3 s by default), so such a gap stops a follow."""
_SLOW_LOG_EVERY_S = 2.0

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
        priority: the loop's thread lowers its nice value by this much when it starts (where permitted;
            server.pipeline.priority); the frame reader it opens inherits it, the models' threads do not.
        realtime: then it runs SCHED_RR at this priority (0: not; where permitted), the reader with it.
    """

    def __init__(
        self,
        source_factory: SourceFactory,
        session_factory: SessionFactory,
        on_output: Callable[[VisionOutput], None],
        *,
        retry_s: float = 2.0,
        gap_s: float = 1.0,
        priority: int = 0,
        realtime: int = 0,
    ) -> None:
        self._source_factory = source_factory
        self._session_factory = session_factory
        self._on_output = on_output
        self.retry_s = retry_s
        self.gap_s = gap_s
        self.priority, self.realtime = int(priority), int(realtime)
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
        self._last_out: tuple[float, int] | None = None  # (monotonic, frame index) of the last output
        self._slow: list[str] = []  # slow outputs not logged yet
        self._slow_logged = -float("inf")
        self._watch = StallWatch(self._thread, "vision loop", self._frames_waiting)

    def start(self) -> None:
        gc_watch.install()  # a long garbage collection stops this loop too: it is said in the log
        self._thread.start()
        self._watch.start()
        threading.Thread(target=self._load_session, name="vision-models", daemon=True).start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._watch.stop()
        self._thread.join(timeout_s)
        if self.session is not None:
            self.session.close()
        if self.source is not None:
            self.source.close()

    def stats(self) -> SourceStats | None:
        """The frame source's counters (None before it opens, or for a source that keeps none)."""
        src = self.source
        return src.stats() if src is not None and hasattr(src, "stats") else None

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
        gc_watch.freeze_startup()  # start-up is over: later full collections walk only newer objects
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
        name_this_thread()
        raise_fast_path(self.priority, self.realtime, "the vision loop (frame reader and tracker)")
        while not self._stop.is_set():
            self._watch.beat()  # one pass of this loop must not take long (server.stall_watch)
            if self.source is None:
                self.source = self._open_source()
                continue
            t_read = time.monotonic()
            frame = self.source.read(0.25)
            if frame is None:
                continue
            self.frame_size = (frame.width, frame.height)
            t_got, cpu0 = time.monotonic(), time.thread_time()
            wall = time.time() - max(0.0, t_got - frame.received_monotonic)
            try:
                self._check_gap(frame)
                out = self._process(frame, wall)
            except Exception:
                log.exception("vision loop: frame %d failed", frame.index)
                continue
            t_done, cpu1 = time.monotonic(), time.thread_time()
            self._on_output(out)
            cpu = (cpu1 - cpu0, time.thread_time() - cpu1)
            self._note_timing(frame, (t_read, t_got, t_done, time.monotonic()), cpu)

    def _frames_waiting(self) -> bool:
        """The source has received a frame within the stall watch's `after_s`: the loop has work."""
        stats = self.stats()
        age = stats.last_frame_age_s if stats is not None else None
        return age is not None and age < self._watch.after_s

    def _note_timing(
        self, frame: Frame, t: tuple[float, float, float, float], cpu: tuple[float, float]
    ) -> None:
        """Log outputs more than SLOW_OUTPUT_S apart, split into where the time went (rate-limited).

        t: monotonic s at read() called, frame returned, session done, callbacks done; cpu: this thread's
        CPU time s in the session's update and in the callbacks. `received` is how old the frame was when
        read() returned it (the reader or the decoder was late), `update` the session's step, `output` the
        callbacks (servo, video, records), each with the CPU this thread got meanwhile (much less than the
        wall time: it waited for a core or for the GIL); frames the loop skipped count as `skipped`."""
        prev, self._last_out = self._last_out, (t[3], frame.index)
        if prev is None or t[3] - prev[0] <= SLOW_OUTPUT_S:
            return
        self._slow.append(
            f"{(t[3] - prev[0]) * 1e3:.0f} ms to frame {frame.index} (waited {(t[1] - t[0]) * 1e3:.0f}, "
            f"received {(t[1] - frame.received_monotonic) * 1e3:.0f} before, "
            f"update {(t[2] - t[1]) * 1e3:.0f} (cpu {cpu[0] * 1e3:.0f}), "
            f"output {(t[3] - t[2]) * 1e3:.0f} (cpu {cpu[1] * 1e3:.0f}), "
            f"skipped {frame.index - prev[1] - 1})"
        )
        if t[3] - self._slow_logged >= _SLOW_LOG_EVERY_S or len(self._slow) >= 8:
            log.warning("vision: slow output: %s", "; ".join(self._slow))
            self._slow, self._slow_logged = [], t[3]

    def _check_gap(self, frame: Frame) -> None:
        """Tell the session about a break in the video (`session.mark_lost`).

        A break: the source reconnected, or it delivered (almost) nothing for more than gap_s (under 2
        frames/s across the stretch; frames this loop skipped while busy were still received and counted
        in Frame.index, so one slow update here is not a break).
        """
        stats = self.stats()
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


def video_message(out: VisionOutput) -> tuple[dict[str, Any], bytes]:
    """The frame for the page's video socket: (header: frame index, capture wall time in ms, the track's
    state, box and outline in frame pixels; the frame as JPEG at quality 80, b"" when it cannot be
    encoded)."""
    bgr = cv2.cvtColor(out.frame.image, cv2.COLOR_RGB2BGR)
    ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 80])
    tr = out.track
    header = {
        "frame": out.frame.index,
        "capture_wall_ms": round(out.wall_time * 1000.0, 1),
        "track": {
            "state": tr.state.value if tr else "idle",
            "box": tr.box.as_list() if tr and tr.box else None,
            "score": tr.score if tr else None,
            "outline": out.outline,
        },
    }
    return header, jpeg.tobytes() if ok else b""
