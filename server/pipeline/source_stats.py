"""What every frame source reports (`SourceStats`), its protocol (`FrameSource`) and its frame counter."""

from __future__ import annotations

import collections
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

from server.pipeline.types import Frame

_FPS_WINDOW_S = 2.0
# A live camera sends 15-60 frames/s: a second without one is a frozen or stopped stream, not jitter.
STALE_AFTER_S = 1.0


@dataclass(frozen=True)
class SourceStats:
    """What a source reports about itself.

    Attributes:
        fps: frames received per second over the last 2 s (0 while stale).
        frames: frames received (live) or returned (file) so far.
        dropped: frames replaced before anyone read them (the consumer fell behind).
        reconnects: connection attempts after the first one (they climb while a stream is down).
        connected: the source is delivering frames now.
        last_frame_age_s: seconds since the last frame arrived, None before the first.
        error: the last error, one line, or None.
    """

    fps: float
    frames: int
    dropped: int
    reconnects: int
    connected: bool
    last_frame_age_s: float | None
    error: str | None

    @property
    def stale(self) -> bool:
        """No frame for more than STALE_AFTER_S (or none yet): the picture on screen is not live."""
        return self.last_frame_age_s is None or self.last_frame_age_s > STALE_AFTER_S


@runtime_checkable
class FrameSource(Protocol):
    """Anything that yields RGB frames."""

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The newest frame not returned before, or None after timeout_s (or at the end of a file)."""
        ...

    def stats(self) -> SourceStats: ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None, /
    ) -> None: ...


class FrameCounter:
    """Frame counts and a sliding-window rate (thread-safe under the owner's lock)."""

    def __init__(self) -> None:
        self.frames = 0
        self.dropped = 0
        self.last_monotonic: float | None = None
        self._times: collections.deque[float] = collections.deque()

    def tick(self, now: float) -> None:
        self.frames += 1
        self.last_monotonic = now
        self._times.append(now)
        while self._times and now - self._times[0] > _FPS_WINDOW_S:
            self._times.popleft()

    def fps(self, now: float) -> float:
        recent = [t for t in self._times if now - t <= _FPS_WINDOW_S]
        if len(recent) < 2 or now - recent[-1] > STALE_AFTER_S:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6)

    def age(self, now: float) -> float | None:
        return None if self.last_monotonic is None else now - self.last_monotonic


class CloseOnExit:
    """`with source:` closes it at the end (a subclass defines `close()`)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
