"""The fast path's box tracker: OpenCV contrib trackers on a frame downscaled per target.

CSRT's and KCF's cost grows with the target's size in pixels, so the frame is scaled (never up) until the
target's longer side is at most `max_side_px`; the scale is chosen at `init` and re-chosen (by a cheap
re-init from the current box) when the target has grown or shrunk by more than 2x since. Boxes in and out
are XYXY pixels of the full frame.

CSRT is tuned for the fast path (measured on simulator renders and photo scenes at 640x480, see
benchmarks/bench_track.py): no colour segmentation (it roughly doubles the cost for no gain), colour-names
features only on colour frames (on grey frames they add channels and let the box drift on a rotating
target), padding 2 target sides instead of 3 (tighter, less inflated boxes) and a PSR threshold that fires
when the target is covered. Its filters live on a square grid of (padded side / cell) cells, and OpenCV's
DFT is several times slower on sizes with a large prime factor (a 37-cell grid costs twice a 36-cell one),
so `init` lowers the scale by up to 15% until the grid side is a product of 2, 3 and 5.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import cv2
import numpy as np

from server.pipeline.egomotion import GlobalShift, best_match
from server.pipeline.errors import PipelineError
from server.pipeline.types import Box

CSRT_PADDING = 2.0
"""CSRT's context around the target, in target sides (OpenCV's default is 3)."""

CSRT_PSR_THRESHOLD = 0.08
"""CSRT reports failure when its correlation peak falls under this. OpenCV's default 0.035 never fires with
the tighter padding; on the simulator's scenes 0.07-0.09 fires within a few frames of the target being
covered and never on a visible, rotating one (0.12 does)."""

EGO_MIN_SHIFT = 0.25
"""With `stabilise`, the camera's motion is taken out of an update only when it moves the ground by more than
this fraction of the target's size (the square root of its box's area) since the last frame (CSRT's
windowed correlation follows smaller steps itself), and only when the target's own look says it went with
the ground: its last patch matches better where the ground took it than where it was in the image (a
target the drone follows well stays put in the image while the ground slides under it)."""

_CSRT_TEMPLATE_PX = 200.0  # OpenCV's default; the padded patch is scaled down to this side
_MAX_SHRINK = 0.15  # the most `init` lowers the scale to reach an FFT-friendly CSRT grid


CsrtOptions = Mapping[str, float | int | bool]
"""Overrides of cv2.TrackerCSRT.Params fields by name (e.g. {"number_of_scales": 17}), for benchmarks."""


CvTracker = cv2.Tracker | cv2.legacy.Tracker
"""An OpenCV tracker: CSRT and KCF (cv2.Tracker), MedianFlow and MOSSE (cv2.legacy.Tracker)."""


def _csrt_params(colour: bool, options: CsrtOptions | None = None) -> cv2.TrackerCSRT.Params:
    params = cv2.TrackerCSRT.Params()
    params.use_segmentation = False
    params.use_color_names = colour
    params.padding = CSRT_PADDING
    params.template_size = _CSRT_TEMPLATE_PX
    params.psr_threshold = CSRT_PSR_THRESHOLD
    for name, value in (options or {}).items():
        if not hasattr(params, name):
            raise TrackerError(f"CSRT has no parameter {name!r}")
        setattr(params, name, value)
    return params


# opencv-contrib 5.x: CSRT and KCF live in the main namespace, MedianFlow and MOSSE only in cv2.legacy.
# A factory takes whether the frame has colour and the CSRT overrides (other kinds ignore them).
_FACTORIES: dict[str, Callable[[bool, CsrtOptions | None], CvTracker]] = {
    "csrt": lambda colour, options: cv2.TrackerCSRT.create(_csrt_params(colour, options)),
    "kcf": lambda colour, options: cv2.TrackerKCF.create(),
    "medianflow": lambda colour, options: cv2.legacy.TrackerMedianFlow.create(),
    "mosse": lambda colour, options: cv2.legacy.TrackerMOSSE.create(),
}
TRACKER_KINDS = tuple(_FACTORIES)
DEFAULT_MAX_SIDE_PX = {"csrt": 64, "kcf": 96, "medianflow": 96, "mosse": 96}
"""Per-kind target size bound (px): KCF loses a scaling target when it sees it at under 80 px."""


def csrt_grid_side(width_px: int, height_px: int, padding: float = CSRT_PADDING) -> int:
    """Side, in cells, of the square grid CSRT's filters use for a width x height px init box.

    Mirrors the arithmetic of OpenCV's TrackerCSRT init (cell 1-4 px by box area, padded square side,
    scaled down to the template size). Only the speed depends on it: a wrong guess costs time, not accuracy.
    """
    cell = min(4, max(1, math.ceil(width_px * height_px / 400.0)))
    pad = padding * math.sqrt(width_px * height_px)
    side = (math.floor(width_px + pad) + math.floor(height_px + pad)) / 2.0
    side = math.floor(side * min(1.0, _CSRT_TEMPLATE_PX / side))
    return side // cell


def has_colour(image: np.ndarray) -> bool:
    """False for a grey frame stored as RGB (equal channels, checked on every 8th pixel)."""
    if image.ndim < 3 or image.shape[2] < 3:
        return False
    sub = image[::8, ::8]
    return not (np.array_equal(sub[..., 0], sub[..., 1]) and np.array_equal(sub[..., 0], sub[..., 2]))


def is_fft_friendly(n: int) -> bool:
    """True when n > 0 has no prime factor above 5 (OpenCV's DFT is fast on such sizes)."""
    if n <= 0:
        return False
    for p in (2, 3, 5):
        while n % p == 0:
            n //= p
    return n == 1


class TrackerError(PipelineError):
    """A tracker kind is unknown or a tracker was used before `init`."""


class BoxTracker:
    """One target's box tracker (CSRT, KCF, MedianFlow or MOSSE) with per-target downscaling.

    Failure is reported when the tracker itself says so (CSRT: its correlation peak falls under its PSR
    threshold, e.g. when the target is covered), when the box leaves the frame (less than `min_visible` of
    it inside), or when it degenerates (a side under `min_side_px`, non-finite values, or an aspect ratio
    beyond `max_aspect`). After a failure `update` may be called again or the tracker re-initialised; a
    CSRT that reported failure has lost its search centre (OpenCV sets it to -1, -1), so only a re-init
    brings it back.
    """

    def __init__(
        self,
        kind: str = "csrt",
        *,
        max_side_px: int | None = None,
        min_side_px: float = 4.0,
        min_visible: float = 0.5,
        max_aspect: float = 8.0,
        csrt_options: CsrtOptions | None = None,
        stabilise: bool = False,
    ) -> None:
        """Args:
        kind: one of TRACKER_KINDS.
        max_side_px: the target's longer side, px, in the frame the tracker sees (>= 16); None: the
            kind's DEFAULT_MAX_SIDE_PX.
        min_side_px: a box side under this (full-frame px) is a failure.
        min_visible: fraction of the box that must lie inside the frame.
        max_aspect: largest allowed width/height (or height/width) ratio.
        csrt_options: CSRT parameter overrides (CsrtOptions); checked here, ignored by other kinds.
        stabilise: follow the camera's own motion (server.pipeline.egomotion.GlobalShift): the tracker
            sees each frame translated back by the ground's accumulated shift since init, so a vehicle's
            tilt does not carry the target out of its search window; when that shifted view would no
            longer hold the target's search window, the tracker is re-initialised on the frame as it is.
        """
        if kind not in _FACTORIES:
            raise TrackerError(f"unknown tracker {kind!r}; choose one of {', '.join(TRACKER_KINDS)}")
        max_side_px = DEFAULT_MAX_SIDE_PX[kind] if max_side_px is None else max_side_px
        if max_side_px < 16:
            raise TrackerError(f"max_side_px must be >= 16 (got {max_side_px})")
        self.kind = kind
        self.max_side_px = int(max_side_px)
        self.min_side_px = float(min_side_px)
        self.min_visible = float(min_visible)
        self.max_aspect = float(max_aspect)
        self.csrt_options = dict(csrt_options or {})
        _csrt_params(True, self.csrt_options)  # an unknown name fails here, not at the first init
        self._ego = GlobalShift() if stabilise else None
        self._offset = (0.0, 0.0)  # full-frame px: the view shows the frame moved back by this
        # stabilise: the target's grey patch in the view and its top-left x, y there
        self._patch: tuple[np.ndarray, int, int] | None = None
        self._inits = 0
        self._tracker: CvTracker | None = None
        self._scale = 1.0
        self._size = (0, 0)  # (w, h) px of the frame the tracker sees
        self._sx = self._sy = 1.0  # exact per-axis factors of that frame (rounded sizes)
        self._box: Box | None = None
        self.failure: str | None = None  # why the last update failed (one line), None when it did not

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
        if b.width < 2 or b.height < 2:
            raise TrackerError(f"cannot track an empty box {box.as_list()} in a {w}x{h} frame")
        self._offset = (0.0, 0.0)
        if self._ego is not None:
            self._ego.reset()
            self._ego.measure(image)
        self._set_scale(w, h, b)
        tracker = _FACTORIES[self.kind](has_colour(image), self.csrt_options)
        view = self._view(image)
        tracker.init(view, self._to_rect(b))
        self._tracker = tracker
        self._box = b
        self._inits += 1
        self._keep_patch(view)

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
        inits = self._inits
        view = self._view(image)
        shift = self._ego.measure(image) if self._ego is not None else None
        big = (
            shift is not None
            and self._box is not None
            and math.hypot(*shift) > EGO_MIN_SHIFT * math.sqrt(self._box.area)
        )
        if big and self._went_with_ground(view, shift):  # type: ignore[arg-type]
            self._offset = (self._offset[0] + shift[0], self._offset[1] + shift[1])  # type: ignore[index]
            view = self._view(image)
        found, rect = self._tracker.update(view)
        h, w = image.shape[:2]
        raw = self._from_rect(rect) if found else None
        if raw is None or not all(math.isfinite(v) for v in raw.as_list()):
            self.failure = f"{self.kind} reported failure" if raw is None else "non-finite box"
            return False, None
        clipped = raw.clipped(w, h)
        self.failure = self._implausible(raw, clipped)
        ok = self.failure is None
        if clipped.width < 1 or clipped.height < 1:
            self.failure = "box left the frame"
            return False, None
        self._box = clipped
        if ok:
            self._maybe_rescale(image, clipped)
            self._maybe_reanchor(image, clipped)
            if inits == self._inits:  # not re-initialised just now (init keeps its own patch)
                self._keep_patch(view)
        return ok, clipped

    def reset(self) -> None:
        """Forget the target."""
        self._tracker = None
        self._box = None
        self._scale = 1.0
        self._offset = (0.0, 0.0)
        self._patch = None

    def _set_scale(self, w: int, h: int, b: Box) -> None:
        """Choose the frame scale for box b in a w x h frame (CSRT: nudged to an FFT-friendly grid)."""
        s0 = min(1.0, self.max_side_px / max(b.width, b.height))
        steps = 16 if self.kind == "csrt" else 1
        for k in range(steps):
            self._apply_scale(w, h, s0 * (1.0 - _MAX_SHRINK * k / max(1, steps - 1)))
            _, _, rw, rh = self._to_rect(b)
            if steps == 1 or is_fft_friendly(csrt_grid_side(rw, rh)):
                return
        self._apply_scale(w, h, s0)

    def _apply_scale(self, w: int, h: int, s: float) -> None:
        self._scale = s
        self._size = (max(8, round(w * s)), max(8, round(h * s))) if s < 1.0 else (w, h)
        self._sx, self._sy = self._size[0] / w, self._size[1] / h

    def _implausible(self, raw: Box, clipped: Box) -> str | None:
        """Why a box is not a track (one line), None when it is plausible."""
        bw, bh = raw.width, raw.height
        if bw < self.min_side_px or bh < self.min_side_px:
            return f"box side under {self.min_side_px:g} px"
        if max(bw / bh, bh / bw) > self.max_aspect:
            return f"box aspect beyond {self.max_aspect:g}"
        if clipped.area < self.min_visible * raw.area:
            return f"less than {self.min_visible:.0%} of the box inside the frame"
        return None

    def _maybe_rescale(self, image: np.ndarray, box: Box) -> None:
        side = max(box.width, box.height) * self._scale
        if side > 2 * self.max_side_px or (self._scale < 1.0 and side < self.max_side_px / 2):
            self.init(image, box)

    def _keep_patch(self, view: np.ndarray) -> None:
        """Remember the target's look in the view (grey, at the tracker's box) for `_went_with_ground`."""
        if self._ego is None or self._box is None:
            return
        x, y, w, h = self._to_rect(self._box)
        x0, y0 = max(0, x), max(0, y)
        self._patch = (cv2.cvtColor(view[y0 : y + h, x0 : x + w], cv2.COLOR_RGB2GRAY), x0, y0)

    def _went_with_ground(self, view: np.ndarray, shift: tuple[float, float]) -> bool:
        """Whether the target's last patch matches better where the ground's shift took it than where it
        was (EGO_MIN_SHIFT); view is this frame as the tracker sees it before the shift is taken out."""
        if self._patch is None:
            return False
        patch, x, y = self._patch
        grey = cv2.cvtColor(view, cv2.COLOR_RGB2GRAY)
        r = EGO_MIN_SHIFT * math.sqrt(patch.shape[0] * patch.shape[1])
        stayed = best_match(grey, patch, x, y, r)
        went = best_match(grey, patch, x + shift[0] * self._sx, y + shift[1] * self._sy, r)
        return went > stayed

    def _maybe_reanchor(self, image: np.ndarray, box: Box) -> None:
        """Re-initialise on the frame as it is when the shifted view no longer holds the search window
        (the target's padded box, CSRT_PADDING sides around it) that the frame itself holds."""
        if self._offset == (0.0, 0.0):
            return
        h, w = image.shape[:2]
        if _window_outside(self._shifted(box, -1.0), w, h) > _window_outside(box, w, h) + 1.0:
            self.init(image, box)

    def _shifted(self, b: Box, sign: float) -> Box:
        ox, oy = sign * self._offset[0], sign * self._offset[1]
        return Box(b.x0 + ox, b.y0 + oy, b.x1 + ox, b.y1 + oy)

    def _view(self, image: np.ndarray) -> np.ndarray:
        view = image
        if self._scale < 1.0:
            # INTER_AREA is slow at factors between 1/2 and 1 and gains nothing there over bilinear.
            interp = cv2.INTER_LINEAR if self._scale > 0.5 else cv2.INTER_AREA
            view = cv2.resize(image, self._size, interpolation=interp)
        if self._offset != (0.0, 0.0):
            m = np.array(
                [[1, 0, -self._offset[0] * self._sx], [0, 1, -self._offset[1] * self._sy]], dtype=np.float32
            )
            view = cv2.warpAffine(view, m, self._size, borderMode=cv2.BORDER_REPLICATE)
        return view

    def _to_rect(self, b: Box) -> tuple[int, int, int, int]:
        """Full-frame box -> the tracker's (x, y, w, h) in its view (scaled, shifted back)."""
        b = self._shifted(b, -1.0)
        x0, y0 = round(b.x0 * self._sx), round(b.y0 * self._sy)
        x1, y1 = round(b.x1 * self._sx), round(b.y1 * self._sy)
        return x0, y0, max(2, x1 - x0), max(2, y1 - y0)

    def _from_rect(self, rect: Sequence[float]) -> Box:
        x, y, w, h = (float(v) for v in rect)
        box = Box(x / self._sx, y / self._sy, (x + w) / self._sx, (y + h) / self._sy)
        return self._shifted(box, 1.0)


def _window_outside(b: Box, w: int, h: int, padding: float = CSRT_PADDING) -> float:
    """How far (px) the box's search window (padding/2 box sides beyond each edge) reaches out of a
    w x h frame, 0 when inside."""
    px, py = 0.5 * padding * b.width, 0.5 * padding * b.height
    return max(0.0, px - b.x0, py - b.y0, b.x1 + px - w, b.y1 + py - h)


def iou(a: Box | None, b: Box | None) -> float:
    """Intersection over union of two XYXY boxes (0 when either is None)."""
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a.x1, b.x1) - max(a.x0, b.x0))
    iy = max(0.0, min(a.y1, b.y1) - max(a.y0, b.y0))
    inter = ix * iy
    union = a.area + b.area - inter
    return inter / union if union > 0 else 0.0
