"""The real-footage benchmark's trackers, all behind one interface (the got10k toolkit's `Tracker`).

`init(image, box)` starts on the first frame with the truth box; `update(image) -> (box | None,
confidence | None)` answers each later frame (None box: "not found"; None confidence: the tracker gives
no score). Images are HxWx3 uint8 RGB, boxes XYXY pixels.

- csrt / kcf / mil: plain OpenCV trackers at full resolution, what a user would write; a failed update is
  "not found", they have no confidence.
- ours: `server.pipeline.session.TrackSession` with the real models, built as `tar-gcs track --redetect
  auto` builds it. Pacing `fast` (as `tar-gcs track --fast`): the first frame's acquisition is awaited,
  then every frame as fast as possible while the slow path runs beside it as live; the fast path and the
  models share the CPU, so the result depends little on other load on the machine. Pacing `realtime`:
  frames fed at the source's rate like a live camera, nothing awaited (a frame is never dropped: when the
  fast path falls behind, the next frame is fed at once); on a loaded machine the models fall behind the
  camera. Its confidence is the session's per-frame score. `server` is whatever is first on the
  import path: the ours-before run puts an older checkout there (benchmarks/real_worker.py).
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import cv2
import numpy as np

BoxList = list[float]
PACES = ("fast", "realtime")
OPENCV_KINDS = {"csrt": cv2.TrackerCSRT.create, "kcf": cv2.TrackerKCF.create, "mil": cv2.TrackerMIL.create}


class Tracker(Protocol):
    name: str

    def init(self, image: np.ndarray, box: BoxList) -> None: ...

    def update(self, image: np.ndarray) -> tuple[BoxList | None, float | None]: ...

    def close(self) -> None: ...


class OpenCVTracker:
    """cv2.TrackerCSRT / KCF / MIL on the full-resolution BGR frame."""

    def __init__(self, kind: str) -> None:
        if kind not in OPENCV_KINDS:
            raise ValueError(f"unknown OpenCV tracker {kind!r}; choose one of {sorted(OPENCV_KINDS)}")
        self.name = kind
        self._tracker: Any = None

    def init(self, image: np.ndarray, box: BoxList) -> None:
        x0, y0, x1, y1 = (round(v) for v in box)
        self._tracker = OPENCV_KINDS[self.name]()
        self._tracker.init(cv2.cvtColor(image, cv2.COLOR_RGB2BGR), (x0, y0, x1 - x0, y1 - y0))

    def update(self, image: np.ndarray) -> tuple[BoxList | None, float | None]:
        ok, (x, y, w, h) = self._tracker.update(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        if not ok or w <= 0 or h <= 0:
            return None, None
        return [float(x), float(y), float(x + w), float(y + h)], None

    def close(self) -> None:
        self._tracker = None


class SessionTracker:
    """The project's TrackSession (box query, --redetect auto), paced `fast` or `realtime` (module doc)."""

    def __init__(self, name: str = "ours", pace: str = "fast") -> None:
        from server.factory import build_detector
        from server.settings import load_settings

        if pace not in PACES:
            raise ValueError(f"unknown pacing {pace!r}; choose one of {PACES}")
        self.name, self.pace = name, pace
        self.settings = load_settings(None, vision={"redetect": "auto"})
        self.detector = build_detector(self.settings)
        self.fps = 30.0
        self._session: Any = None
        self._k = 0
        self._t0 = 0.0
        self.last_ms = 0.0  # the last session.update's own time, ms (the pacing sleep left out)

    def start(self, fps: float) -> None:
        """Set the source's frame rate for the next sequence (the pacing clock)."""
        self.fps = fps

    def init(self, image: np.ndarray, box: BoxList) -> None:
        from server.factory import build_track_session
        from server.pipeline.types import Box

        self.close()
        if hasattr(self.detector, "reset"):
            self.detector.reset()
        self._session = build_track_session(self.settings, self.detector)
        self._session.set_queries([Box(*box)])
        self._k, self._t0 = 0, time.monotonic()
        self._step(image)
        if self.pace == "fast":
            self._session.wait_worker()

    def _step(self, image: np.ndarray) -> Any:
        from server.pipeline.types import Frame

        delay = self._t0 + self._k / self.fps - time.monotonic()
        if self.pace == "realtime" and delay > 0:
            time.sleep(delay)
        t0 = time.perf_counter()
        state = self._session.update(Frame(image, self._k, self._k / self.fps, time.monotonic()))
        self.last_ms = (time.perf_counter() - t0) * 1e3
        self._k += 1
        return state

    def update(self, image: np.ndarray) -> tuple[BoxList | None, float | None]:
        state = self._step(image)
        box = None if state.box is None else [float(v) for v in state.box.as_list()]
        return box, None if state.score is None else float(state.score)

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None


def make(name: str, pace: str = "fast") -> Tracker:
    """A tracker by name: csrt, kcf, mil, or ours* (the session of whatever `server` is importable)."""
    if name in OPENCV_KINDS:
        return OpenCVTracker(name)
    if name.startswith("ours"):
        return SessionTracker(name, pace)
    raise ValueError(f"unknown tracker {name!r}; choose from {[*sorted(OPENCV_KINDS), 'ours']}")


def run_sequence(tracker: Tracker, frames: Any, first_box: BoxList, fps: float) -> dict:
    """Run a tracker over one sequence's frames (an iterator of RGB images).

    Returns:
        {"boxes": per frame XYXY or None, "confidence": per frame or None, "ms": per update (a paced
        tracker's own time, without the wait for the frame's time)}: frame 0 is the init frame (its box is
        the truth box given, confidence None).
    """
    if hasattr(tracker, "start"):
        tracker.start(fps)  # type: ignore[attr-defined]
    it = iter(frames)
    tracker.init(next(it), first_box)
    boxes: list[BoxList | None] = [list(first_box)]
    confidence: list[float | None] = [None]
    ms: list[float] = []
    for image in it:
        t0 = time.perf_counter()
        box, conf = tracker.update(image)
        ms.append(getattr(tracker, "last_ms", (time.perf_counter() - t0) * 1e3))
        boxes.append(box)
        confidence.append(conf)
    return {"boxes": boxes, "confidence": confidence, "ms": ms}
