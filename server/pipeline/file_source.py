"""A video file as a frame source, paced at its own rate like a live stream, or as fast as it decodes."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import av

from server.pipeline.errors import SourceError, one_line
from server.pipeline.source_stats import CloseOnExit, FrameCounter, SourceStats
from server.pipeline.types import Frame


class FileSource(CloseOnExit):
    """A video file, paced at its own frame rate like a live stream, or as fast as it decodes.

    Args:
        path: a video file PyAV can read.
        paced: True: frames come at the file's rate from the first `read()`, and frames the consumer was
            too slow for are skipped (counted as dropped). False: every frame, as fast as possible.

    Raises:
        SourceError: the file is missing, unreadable, or has no decodable video frame.
    """

    def __init__(self, path: str | Path, *, paced: bool = True):
        self.path, self.paced = Path(path), paced
        if not self.path.is_file():
            raise SourceError(f"video file {self.path} does not exist")
        try:
            self._container = av.open(str(self.path))
            stream = self._container.streams.video[0]
        except (av.FFmpegError, OSError, IndexError) as exc:
            raise SourceError(f"cannot read video file {self.path}: {one_line(exc)}") from exc
        rate = stream.average_rate or stream.guessed_rate
        self.frame_rate = float(rate) if rate else 30.0
        self._frames = self._container.decode(stream)
        self._index = 0
        self._pending: Any = None
        self._start: float | None = None
        self._count = FrameCounter()
        self._error: str | None = None
        self.eof = False
        first = self._peek()
        if first is None:
            self._container.close()
            raise SourceError(f"cannot read video file {self.path}: no decodable video frame")
        self._t0 = self._frame_time(first[1], 0)

    def _frame_time(self, frame: Any, index: int) -> float:
        return float(frame.time) if frame.time is not None else index / self.frame_rate

    def _peek(self) -> tuple[int, Any] | None:
        """The next decoded (index, av.VideoFrame) without consuming it; None at the end."""
        if self._pending is None and not self.eof:
            try:
                self._pending = (self._index, next(self._frames))
                self._index += 1
            except StopIteration:
                self.eof = True
            except (av.FFmpegError, OSError) as exc:
                self.eof, self._error = True, f"decoding {self.path} failed: {one_line(exc)}"
        return self._pending

    def _due_s(self, item: tuple[int, Any]) -> float:
        """When item is due, s after the first read."""
        return self._frame_time(item[1], item[0]) - self._t0

    def _take(self, item: tuple[int, Any] | None = None) -> Frame:
        """Convert item (default: consume the pending frame) to a Frame."""
        if item is None:
            item, self._pending = self._pending, None
        index, frame = item
        now = time.monotonic()
        self._count.tick(now)
        t = self._frame_time(frame, index)
        return Frame(image=frame.to_ndarray(format="rgb24"), index=index, t=t, received_monotonic=now)

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame (paced: the newest one that is due), or None at the end or after timeout_s."""
        if not self.paced:
            return self._take() if self._peek() is not None else None
        now = time.monotonic()
        if self._start is None:
            self._start = now
        elapsed = now - self._start
        latest = None
        while (nxt := self._peek()) is not None and self._due_s(nxt) <= elapsed:
            if latest is not None:
                self._count.dropped += 1
            latest, self._pending = nxt, None
        if latest is not None:
            return self._take(latest)
        if nxt is None:
            return None
        wait = self._due_s(nxt) - elapsed
        time.sleep(min(wait, timeout_s))
        return self._take() if wait <= timeout_s else None

    def stats(self) -> SourceStats:
        now = time.monotonic()
        return SourceStats(
            fps=self._count.fps(now),
            frames=self._count.frames,
            dropped=self._count.dropped,
            reconnects=0,
            connected=not self.eof,
            last_frame_age_s=self._count.age(now),
            error=self._error,
        )

    def close(self) -> None:
        self.eof = True
        self._container.close()
