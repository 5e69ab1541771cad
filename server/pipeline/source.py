"""Frame sources: an RTSP stream (PyAV, low latency), a video file, a camera.

Every source yields `Frame`s (HxWx3 uint8 RGB) through `read(timeout_s)` and reports `stats()`. Live
sources (RTSP, camera) read on their own thread into a one-frame slot: the latest frame wins, so a slow
consumer never builds a backlog (frames it never saw count as `dropped`). The RTSP reader reconnects with
exponential backoff (0.5 s .. 5 s) and never blocks longer than its timeout.
"""

from __future__ import annotations

import logging
import threading
import time

import av
import numpy as np

from server.pipeline.errors import SourceError, one_line
from server.pipeline.file_source import FileSource
from server.pipeline.priority import name_this_thread
from server.pipeline.source_stats import (
    STALE_AFTER_S,
    CloseOnExit,
    FrameCounter,
    FrameSource,
    SourceStats,
)
from server.pipeline.types import Frame

__all__ = [
    "STALE_AFTER_S",
    "CameraSource",
    "FileSource",
    "FrameSource",
    "RtspSource",
    "SourceStats",
    "open_source",
]

log = logging.getLogger(__name__)

BACKOFF_MIN_S = 0.5
BACKOFF_MAX_S = 5.0


class _LiveSource(CloseOnExit):
    """A reader thread filling a one-frame slot; subclasses implement `_run()`."""

    def __init__(self, name: str) -> None:
        self._cond = threading.Condition()
        self._slot: Frame | None = None
        self._count = FrameCounter()
        self._reconnects = 0
        self._connected = False
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._named_run, daemon=True, name=name)

    def _named_run(self) -> None:
        name_this_thread()
        self._run()

    def _run(self) -> None:
        raise NotImplementedError

    def _put(self, image: np.ndarray, t: float | None) -> None:
        now = time.monotonic()
        with self._cond:
            if self._slot is not None:
                self._count.dropped += 1
            self._slot = Frame(
                image=image, index=self._count.frames, t=t if t is not None else now, received_monotonic=now
            )
            self._count.tick(now)
            back = self._error is not None  # the first frame after a failure the log told of
            self._connected, self._error = True, None
            self._cond.notify_all()
        if back:
            log.warning("video: frames arriving again (reconnect %d)", self._reconnects)

    def _set_state(self, *, connected: bool, error: str | None = None) -> None:
        """The reader's state; a new error is logged once (a retry that fails the same way is not)."""
        with self._cond:
            self._connected = connected
            new = error is not None and error != self._error
            if error is not None:
                self._error = error
        if new:
            log.warning("video: %s (retrying)", error)

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The newest frame not returned before, or None when none arrives within timeout_s."""
        with self._cond:
            if self._slot is None:
                self._cond.wait_for(lambda: self._slot is not None or self._stop.is_set(), timeout_s)
            frame, self._slot = self._slot, None
        return frame

    def stats(self) -> SourceStats:
        now = time.monotonic()
        with self._cond:
            return SourceStats(
                fps=self._count.fps(now),
                frames=self._count.frames,
                dropped=self._count.dropped,
                reconnects=self._reconnects,
                connected=self._connected,
                last_frame_age_s=self._count.age(now),
                error=self._error,
            )

    def _backoff(self, delay_s: float) -> float:
        """Wait delay_s (or until closed); the next, doubled delay."""
        self._stop.wait(delay_s)
        return min(delay_s * 2.0, BACKOFF_MAX_S)

    def close(self, timeout_s: float = 6.0) -> None:
        """Stop the reader thread (waits at most timeout_s for it to leave a blocking read)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)


class RtspSource(_LiveSource):
    """An RTSP stream read by PyAV on a background thread; the latest frame wins.

    `Frame.index` counts frames received since construction (across reconnects); `Frame.t` is the stream's
    PTS in s (it restarts when the stream does). Construction never blocks: an unreachable URL shows in
    `stats()` (connected False, error, reconnects climbing) while the reader keeps retrying.

    Args:
        url: rtsp:// or rtsps:// URL.
        transport: "tcp" or "udp".
        timeout_s: socket / read timeout, s: a silent stream counts as dead after this long.
        low_latency: fflags=nobuffer, flags=low_delay, slice threading and a short probe (measured
            37 ms vs 104 ms glass-to-glass on loopback, first frame ~0.2 s vs ~1.5 s after opening);
            False uses PyAV's defaults (for comparisons).
    """

    def __init__(self, url: str, *, transport: str = "tcp", timeout_s: float = 5.0, low_latency: bool = True):
        if transport not in ("tcp", "udp"):
            raise SourceError(f"RTSP transport must be 'tcp' or 'udp', not {transport!r}")
        if not timeout_s > 0:
            raise SourceError(f"RTSP timeout must be positive, got {timeout_s}")
        super().__init__(name="rtsp-source")
        self.url, self.transport, self.timeout_s, self.low_latency = url, transport, timeout_s, low_latency
        self._thread.start()

    def _options(self) -> dict[str, str]:
        opts = {"rtsp_transport": self.transport, "timeout": str(int(self.timeout_s * 1e6))}
        if self.low_latency:
            # A short probe: the SDP already names the codec; FFmpeg's default 5 s probe costs ~1.3 s here.
            opts |= {
                "fflags": "nobuffer",
                "flags": "low_delay",
                "analyzeduration": "100000",
                "probesize": "32768",
            }
        return opts

    def _run(self) -> None:
        delay = BACKOFF_MIN_S
        first = True
        while not self._stop.is_set():
            if not first:
                with self._cond:
                    self._reconnects += 1
            first = False
            if self._session():
                delay = BACKOFF_MIN_S
            delay = self._backoff(delay)

    def _session(self) -> bool:
        """One connection: open, decode until the stream ends or fails; True when frames arrived."""
        try:
            container = av.open(self.url, options=self._options(), timeout=(self.timeout_s, self.timeout_s))
        except (av.FFmpegError, OSError) as exc:
            self._set_state(connected=False, error=f"cannot open {self.url}: {one_line(exc)}")
            return False
        before = self._count.frames
        try:
            stream = container.streams.video[0]
            if self.low_latency:
                stream.codec_context.thread_type = "SLICE"
            for frame in container.decode(stream):
                self._put(frame.to_ndarray(format="rgb24"), frame.time)
                if self._stop.is_set():
                    break
            error = f"stream {self.url} ended"
        except (av.FFmpegError, OSError, IndexError) as exc:
            error = f"stream {self.url} failed: {one_line(exc)}"
        finally:
            container.close()
        self._set_state(connected=False, error=None if self._stop.is_set() else error)
        return self._count.frames > before


class CameraSource(_LiveSource):
    """A local camera through OpenCV (V4L2 on Linux); the latest frame wins.

    Args:
        index: camera index (0 = /dev/video0).

    Raises:
        SourceError: no camera answers at that index.
    """

    def __init__(self, index: int):
        import cv2

        super().__init__(name="camera-source")
        self.index = index
        self._cap = cv2.VideoCapture(index)
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(f"no camera at index {index} (is a camera connected, e.g. /dev/video{index}?)")
        self._connected = True
        self._thread.start()

    def _run(self) -> None:
        import cv2

        failures = 0
        delay = BACKOFF_MIN_S
        while not self._stop.is_set():
            ok, bgr = self._cap.read()
            if ok:
                failures, delay = 0, BACKOFF_MIN_S
                self._put(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None)
                continue
            failures += 1
            if failures >= 10:
                self._set_state(connected=False, error=f"camera {self.index} stopped delivering frames")
                delay = self._backoff(delay)
                with self._cond:
                    self._reconnects += 1
                self._cap.open(self.index)
        self._cap.release()


def open_source(spec: str, *, paced: bool = True, timeout_s: float = 5.0) -> FrameSource:
    """A frame source for spec: rtsp:// or rtsps:// URL, a camera index ("0"), or a video file path.

    Raises:
        SourceError: the spec names nothing readable (one clear line).
    """
    spec = str(spec).strip()
    if spec.lower().startswith(("rtsp://", "rtsps://")):
        return RtspSource(spec, timeout_s=timeout_s)
    if spec.isdigit():
        return CameraSource(int(spec))
    if "://" in spec:
        raise SourceError(
            f"unsupported source {spec!r} (expected rtsp://, rtsps://, a camera index or a file)"
        )
    return FileSource(spec, paced=paced)
