"""The camera's own motion between two frames, as one image translation (phase correlation).

A drone's camera is body-fixed: when the vehicle tilts to brake or to start (a few degrees within a fifth of
a second) the whole ground slides across the image by tens of pixels a frame, more than a correlation
tracker's search window takes when the fast path also skips a frame. The dominant translation between
consecutive frames, measured on small grey copies, lets the tracker look where the target went with the
ground (server.pipeline.track.BoxTracker(stabilise=True)).
"""

from __future__ import annotations

import cv2
import numpy as np

SMALL_WIDTH_PX = 160
"""Width of the grey copy the shift is measured on (its height keeps the aspect)."""

MIN_RESPONSE = 0.5
"""Phase correlation's peak is the share of the two images' spectral content that agrees on one common
translation (1 for a pure shift, ~0.1 between unrelated frames). The shift is used when most of the image
(more than half) moves as one; otherwise there is no one camera motion to follow and the answer is None."""


class GlobalShift:
    """Frame-to-frame image translation of a video, one frame at a time.

    `measure(image)` compares the image with the one given before it; the first call, or a call after
    `reset`, only remembers the image. Shifts are full-frame pixels (x right, y down): where a static
    point of the previous frame is in this one.
    """

    def __init__(self, small_width_px: int = SMALL_WIDTH_PX, min_response: float = MIN_RESPONSE) -> None:
        self.small_width_px = int(small_width_px)
        self.min_response = float(min_response)
        self._prev: np.ndarray | None = None
        self._window: np.ndarray | None = None
        self.response = 0.0  # the last measurement's peak (0..1)

    def reset(self) -> None:
        """Forget the previous frame."""
        self._prev = None

    def measure(self, image: np.ndarray) -> tuple[float, float] | None:
        """The translation (dx, dy) px from the previous image to `image` (HxWx3 uint8 RGB or HxW grey).

        Returns None for the first image, for a change of size, and when the peak's response is under
        `min_response` (no one motion: a mostly moving scene, a cut, a flat image).
        """
        h, w = image.shape[:2]
        sw = min(self.small_width_px, w)
        sh = max(8, round(h * sw / w))
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        small = cv2.resize(grey, (sw, sh), interpolation=cv2.INTER_AREA).astype(np.float32)
        prev, self._prev = self._prev, small
        if prev is None or prev.shape != small.shape:
            self.response = 0.0
            return None
        if self._window is None or self._window.shape != small.shape:
            self._window = cv2.createHanningWindow((sw, sh), cv2.CV_32F)
        (dx, dy), self.response = cv2.phaseCorrelate(prev, small, self._window)
        if not self.response >= self.min_response:
            return None
        return float(dx) * w / sw, float(dy) * h / sh


def best_match(image: np.ndarray, patch: np.ndarray, x: float, y: float, radius: float) -> float:
    """Highest normalised cross-correlation (-1..1) of `patch` placed with its top-left corner within
    `radius` px of (x, y) in `image` (both 2-D uint8 or float32); -1 when that region leaves the image."""
    ph, pw = patch.shape[:2]
    r = max(1, round(radius))
    x0, y0 = round(x) - r, round(y) - r
    x1, y1 = round(x) + pw + r, round(y) + ph + r
    h, w = image.shape[:2]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if x1 - x0 < pw or y1 - y0 < ph or ph < 4 or pw < 4:
        return -1.0
    scores = cv2.matchTemplate(image[y0:y1, x0:x1], patch, cv2.TM_CCOEFF_NORMED)
    return float(scores.max())
