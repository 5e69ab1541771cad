"""The fast path's box tracker: OpenCV contrib trackers on a frame downscaled per target.

CSRT's and KCF's cost grows with the target's size in pixels, so the frame is scaled (never up) until the
target's longer side is at most `max_side_px`; the scale is chosen at `init` and re-chosen (by a cheap
re-init from the current box) when the target has grown or shrunk by more than 2x since. Boxes in and out
are XYXY pixels of the full frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from server.pipeline.errors import PipelineError
from server.pipeline.types import Box

# opencv-contrib 5.x: CSRT and KCF live in the main namespace, MedianFlow and MOSSE only in cv2.legacy.
_FACTORIES: dict[str, Callable[[], object]] = {
    "csrt": lambda: cv2.TrackerCSRT.create(_csrt_params()),
    "kcf": lambda: cv2.TrackerKCF.create(),
    "medianflow": lambda: cv2.legacy.TrackerMedianFlow_create(),
    "mosse": lambda: cv2.legacy.TrackerMOSSE_create(),
}
TRACKER_KINDS = tuple(_FACTORIES)


def _csrt_params() -> object:
    # The colour-segmentation step roughly doubles CSRT's cost on a small patch for no gain in IoU on
    # our scenes (measured at 640x480); channel weights and HOG stay on.
    params = cv2.TrackerCSRT_Params()
    params.use_segmentation = False
    return params


class TrackerError(PipelineError):
    """A tracker kind is unknown or a tracker was used before `init`."""


class BoxTracker:
    """One target's box tracker (CSRT, KCF, MedianFlow or MOSSE) with per-target downscaling.

    Failure is reported when the tracker itself says so, when the box leaves the frame (less than
    `min_visible` of it inside), or when it degenerates (a side under `min_side_px`, non-finite values,
    or an aspect ratio beyond `max_aspect`). After a failure the tracker keeps its state; `update` may be
    called again (it may recover) or it may be re-initialised.
    """

    def __init__(
        self,
        kind: str = "csrt",
        *,
        max_side_px: int = 96,
        min_side_px: float = 4.0,
        min_visible: float = 0.5,
        max_aspect: float = 8.0,
    ) -> None:
        """Args:
        kind: one of TRACKER_KINDS.
        max_side_px: the target's longer side, px, in the frame the tracker sees (>= 16).
        min_side_px: a box side under this (full-frame px) is a failure.
        min_visible: fraction of the box that must lie inside the frame.
        max_aspect: largest allowed width/height (or height/width) ratio.
        """
        if kind not in _FACTORIES:
            raise TrackerError(f"unknown tracker {kind!r}; choose one of {', '.join(TRACKER_KINDS)}")
        if max_side_px < 16:
            raise TrackerError(f"max_side_px must be >= 16 (got {max_side_px})")
        self.kind = kind
        self.max_side_px = int(max_side_px)
        self.min_side_px = float(min_side_px)
        self.min_visible = float(min_visible)
        self.max_aspect = float(max_aspect)
        self._tracker: object | None = None
        self._scale = 1.0
        self._box: Box | None = None

    @property
    def scale(self) -> float:
        """Factor from full-frame pixels to the tracker's frame (<= 1)."""
        return self._scale

    @property
    def box(self) -> Box | None:
        """The last box the tracker reported (full-frame XYXY px), or the init box."""
        return self._box

    @property
    def initialized(self) -> bool:
        return self._tracker is not None

    def init(self, image: np.ndarray, box: Box) -> None:
        """Start tracking `box` in `image`.

        Args:
            image: HxWx3 uint8 RGB.
            box: XYXY px; clipped to the frame.

        Raises:
            TrackerError: the box is empty after clipping.
        """
        h, w = image.shape[:2]
        b = box.clipped(w, h)
        if b.x1 - b.x0 < 2 or b.y1 - b.y0 < 2:
            raise TrackerError(f"cannot track an empty box {box.as_list()} in a {w}x{h} frame")
        side = max(b.x1 - b.x0, b.y1 - b.y0)
        self._scale = min(1.0, self.max_side_px / side)
        tracker = _FACTORIES[self.kind]()
        tracker.init(self._view(image), self._to_rect(b))
        self._tracker = tracker
        self._box = b

    def update(self, image: np.ndarray) -> tuple[bool, Box | None]:
        """Track into the next frame.

        Args:
            image: HxWx3 uint8 RGB, same size as at init.

        Returns:
            (ok, box): box is the tracker's estimate clipped to the frame (XYXY px), None when the tracker
            gave nothing usable; ok is False on any failure (see the class docstring).
        """
        if self._tracker is None:
            raise TrackerError("BoxTracker.update called before init")
        found, rect = self._tracker.update(self._view(image))
        h, w = image.shape[:2]
        raw = self._from_rect(rect) if found else None
        if raw is None or not all(math.isfinite(v) for v in raw.as_list()):
            return False, None
        clipped = raw.clipped(w, h)
        ok = self._plausible(raw, clipped)
        if clipped.x1 - clipped.x0 < 1 or clipped.y1 - clipped.y0 < 1:
            return False, None
        self._box = clipped
        if ok:
            self._maybe_rescale(image, clipped)
        return ok, clipped

    def reset(self) -> None:
        """Forget the target."""
        self._tracker = None
        self._box = None
        self._scale = 1.0

    def _plausible(self, raw: Box, clipped: Box) -> bool:
        bw, bh = raw.x1 - raw.x0, raw.y1 - raw.y0
        if bw < self.min_side_px or bh < self.min_side_px:
            return False
        if max(bw / bh, bh / bw) > self.max_aspect:
            return False
        return clipped.area >= self.min_visible * raw.area

    def _maybe_rescale(self, image: np.ndarray, box: Box) -> None:
        side = max(box.x1 - box.x0, box.y1 - box.y0) * self._scale
        if side > 2 * self.max_side_px or (self._scale < 1.0 and side < self.max_side_px / 2):
            self.init(image, box)

    def _view(self, image: np.ndarray) -> np.ndarray:
        if self._scale >= 1.0:
            return image
        h, w = image.shape[:2]
        size = (max(8, round(w * self._scale)), max(8, round(h * self._scale)))
        return cv2.resize(image, size, interpolation=cv2.INTER_AREA)

    def _to_rect(self, b: Box) -> tuple[int, int, int, int]:
        s = self._scale
        x, y = round(b.x0 * s), round(b.y0 * s)
        return x, y, max(2, round((b.x1 - b.x0) * s)), max(2, round((b.y1 - b.y0) * s))

    def _from_rect(self, rect: tuple[float, float, float, float]) -> Box:
        s = self._scale
        x, y, w, h = (float(v) / s for v in rect)
        return Box(x, y, x + w, y + h)


def iou(a: Box | None, b: Box | None) -> float:
    """Intersection over union of two XYXY boxes (0 when either is None)."""
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a.x1, b.x1) - max(a.x0, b.x0))
    iy = max(0.0, min(a.y1, b.y1) - max(a.y0, b.y0))
    inter = ix * iy
    union = a.area + b.area - inter
    return inter / union if union > 0 else 0.0
