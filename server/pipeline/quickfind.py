"""Quick re-detection: find the lost target again without SAM, from DINO peaks and its last appearance.

A search (server.pipeline.jobs) costs one SAM embedding (~1 s live on 2 cores beside the simulator)
whenever the DINO similarity map has a peak; the DINO map alone costs ~0.2 s. The target usually comes back
looking as it did when it was lost (same altitude, same object), so before SAM the search tries this:
around each of the strongest DINO peaks, normalised cross-correlation with the target's anchor appearance
(a grey crop of its first verified box, at a few rotations since a walking target turns, and at its own
size, 15 % smaller and 18 % larger: the best of them) places a box. The box is accepted only when that
correlation reaches `min_ncc` and the DINO match of the box (Detector.match_in_box, comparable with a
detection's similarity) reaches the search's threshold. If no peak passes, the search goes on with SAM.

Pixels: XYXY, x right, y down, on the search frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from server.pipeline.detector_like import DetectorLike
from server.pipeline.track import iou
from server.pipeline.types import Box, Frame

ANGLES_DEG = tuple(range(-90, 91, 15))  # a square target seen from above looks the same every 90 deg
SCALES = (1.0, 0.85, 1.18)  # the appearance at its own size, a little smaller and larger
MIN_NCC = 0.5
MAX_PEAKS = 3
MIN_SIDE_PX = 8
# look_in_boxes: a square object's axis-aligned box holds 1 to 2 times its area as it turns, so a look
# resized to a box's area is off by up to sqrt(2) either way: scales 2^(k/4), k = -2..2
LOOK_SCALES = tuple(2.0 ** (k / 4.0) for k in range(-2, 3))
MATCH_SIDE_PX = 48  # templates with a longer side are matched downscaled to it
REFIND_NCC = 0.7  # refind_near: least correlation of the anchor beside a failed tracker's last box
AWAY_IOU = 0.3  # quick_find(away_from=): a placement overlapping that box this much is the same place


@dataclass(frozen=True)
class QuickHit:
    """A quick re-detection: the box, its DINO match to the query, the correlation that placed it."""

    box: Box
    score: float
    ncc: float


def grey(image: np.ndarray) -> np.ndarray:
    """HxW uint8 grey of an HxWx3 uint8 RGB (or already grey) image."""
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def appearance_crop(image: np.ndarray, box: Box) -> np.ndarray | None:
    """The grey crop (h, w) uint8 of `box` on an HxWx3 RGB image, None when it is too small or off-frame."""
    h, w = image.shape[:2]
    b = box.clipped(w, h)
    x0, y0, x1, y1 = round(b.x0), round(b.y0), round(b.x1), round(b.y1)
    if x1 - x0 < MIN_SIDE_PX or y1 - y0 < MIN_SIDE_PX:
        return None
    return np.ascontiguousarray(grey(image[y0:y1, x0:x1]))


def _rotated(template: np.ndarray, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The template rotated about its centre and the mask (uint8 0/255) of its inscribed disc."""
    h, w = template.shape
    rot = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, 1.0)
    out = cv2.warpAffine(template, rot, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    mask = np.zeros((h, w), np.uint8)
    cv2.circle(mask, (w // 2, h // 2), max(1, int(0.45 * min(w, h))), 255, -1)
    return out, mask


@dataclass(frozen=True)
class _Prepared:
    """A template ready to match: its full size, the factor k it is matched at, its rotations at that size."""

    shape: tuple[int, int]
    k: float
    rotations: list[tuple[np.ndarray, np.ndarray]]


def _prepare(template: np.ndarray, match_side_px: float = math.inf) -> _Prepared:
    """Rotations (ANGLES_DEG) of `template` (h, w) uint8, downscaled first when its longer side exceeds
    match_side_px (a large target is matched at reduced size: same placement, a fraction of the cost)."""
    th, tw = template.shape
    k = min(1.0, match_side_px / max(th, tw))
    small = template
    if k < 1.0:
        size = (max(1, round(tw * k)), max(1, round(th * k)))
        small = cv2.resize(template, size, interpolation=cv2.INTER_AREA)
    return _Prepared((th, tw), k, [_rotated(small, a) for a in ANGLES_DEG])


def _best_match(window: np.ndarray, prepared: _Prepared) -> tuple[float, tuple[int, int]]:
    """Best masked NCC of the prepared template at any of its rotations over `window` (at the prepared
    size): (ncc, (x, y) top-left)."""
    best, where = -1.0, (0, 0)
    for tpl, mask in prepared.rotations:
        res = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED, mask=mask)
        res = np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)
        _, value, _, loc = cv2.minMaxLoc(res)
        if value > best:
            best, where = float(value), (int(loc[0]), int(loc[1]))
    return best, where


def ncc_at(image: np.ndarray, box: Box, appearance: np.ndarray, slack_px: int = 10) -> float:
    """Best masked NCC (any rotation of ANGLES_DEG) of `appearance` within `box` grown by slack_px.

    Args:
        image: HxWx3 uint8 RGB (or HxW grey) frame.
        box: XYXY pixels, where the appearance is expected.
        appearance: (h, w) uint8 grey crop.

    Returns:
        The correlation in [-1, 1]; -1 when the window cannot hold the appearance (box at the border).
    """
    img = grey(image)
    th, tw = appearance.shape
    cx, cy = (box.x0 + box.x1) / 2.0, (box.y0 + box.y1) / 2.0
    x0, y0 = int(max(0, cx - tw / 2.0 - slack_px)), int(max(0, cy - th / 2.0 - slack_px))
    window = img[y0 : y0 + th + 2 * slack_px, x0 : x0 + tw + 2 * slack_px]
    if window.shape[0] < th or window.shape[1] < tw:
        return -1.0
    return _best_match(window, _prepare(appearance))[0]


def look_in_boxes(
    image: np.ndarray, boxes: list[Box], look: np.ndarray, slack_px: float = 10.0
) -> np.ndarray:
    """The best masked NCC (any rotation of ANGLES_DEG, any of LOOK_SCALES) of a grey look resized to each
    box's area, within the box grown by slack_px: one score per box, NaN where no window can hold the look
    (frame edge).

    The look (a template picture's object) has a scale of its own, hence the resize (uniform), and its box
    and a box in the frame hold the object turned differently, hence the scales. Each box's window and the
    look are matched downscaled so that the look's longer side is at most MATCH_SIDE_PX.

    Args:
        image: HxWx3 uint8 RGB (or HxW grey) frame.
        boxes: XYXY pixel boxes on it.
        look: (h, w) uint8 grey picture of the object.

    Returns:
        (len(boxes),) float64 correlations in [-1, 1], or NaN.
    """
    img, out = grey(image), np.full(len(boxes), np.nan)
    (height, width), (lh, lw) = img.shape, look.shape
    prepared: dict[tuple[int, int], _Prepared] = {}  # boxes of one size (a box and its negatives) share them
    for i, box in enumerate(boxes):
        for scale in LOOK_SCALES:
            f = scale * math.sqrt(max(box.area, 1.0) / (lh * lw))  # look pixels -> frame pixels
            k = min(1.0, MATCH_SIDE_PX / (f * max(lh, lw)))  # frame pixels -> matched pixels
            tw, th = round(lw * f * k), round(lh * f * k)
            if min(tw, th) < MIN_SIDE_PX:
                continue
            if (tw, th) not in prepared:
                prepared[(tw, th)] = _prepare(cv2.resize(look, (tw, th), interpolation=cv2.INTER_AREA))
            (cx, cy), hw, hh = box.center, (tw / 2.0 + slack_px * k) / k, (th / 2.0 + slack_px * k) / k
            x0, y0 = max(0, round(cx - hw)), max(0, round(cy - hh))
            x1, y1 = min(width, round(cx + hw)), min(height, round(cy + hh))
            if x1 <= x0 or y1 <= y0:  # the window, clipped to the frame, is empty
                continue
            crop = img[y0:y1, x0:x1]
            window = cv2.resize(crop, None, fx=k, fy=k, interpolation=cv2.INTER_AREA) if k < 1.0 else crop
            if window.shape[0] >= th and window.shape[1] >= tw:
                out[i] = np.fmax(out[i], _best_match(window, prepared[(tw, th)])[0])
    return out


def quick_find(
    detector: DetectorLike,
    frame: Frame,
    query: np.ndarray,
    appearance: np.ndarray,
    accept: float,
    *,
    min_ncc: float = MIN_NCC,
    max_peaks: int = MAX_PEAKS,
    tried: list[str] | None = None,
    away_from: Box | None = None,
) -> QuickHit | None:
    """The lost target near one of the DINO peaks, placed by its appearance, or None (then run SAM).

    Args:
        detector: a server.pipeline.detect.Detector (peaks, match_in_box).
        frame: the search frame.
        query: (384,) unit descriptor the search looks for.
        appearance: (h, w) uint8 grey crop of the target's last verified tracked box.
        accept: least DINO match of the placed box (the search's threshold).
        min_ncc: least correlation of the appearance at the placed box.
        max_peaks: how many peaks, strongest first, are tried.
        tried: when given, gets one line per peak tried (where, its correlation, its DINO match) for the
            log of a miss.
        away_from: a check's tracked box: a placement overlapping it (IoU >= AWAY_IOU) is where the tracker
            already is, not an answer; the next peak is tried.
    """
    img = grey(frame.image)
    peaks = detector.peaks(frame, query, max_peaks)
    scaled = [appearance if k == 1.0 else cv2.resize(appearance, None, fx=k, fy=k) for k in SCALES]
    templates = [_prepare(t, MATCH_SIDE_PX) for t in scaled] if peaks else []  # once for every peak
    for x, y, _ in peaks:
        placed = [_place(img, tpl, (x, y)) for tpl in templates]  # the best scale at this peak
        ncc, box = max((p for p in placed if p is not None), key=lambda p: p[0], default=(-1.0, None))
        weak = box is None or ncc < min_ncc
        if weak or iou(box, away_from) >= AWAY_IOU:
            if tried is not None:
                tried.append(f"({x:.0f},{y:.0f}) ncc {ncc:.2f}{'' if weak else ' (the tracked box)'}")
            continue
        score = float(detector.match_in_box(frame, query, box))  # type: ignore[arg-type]  # not weak: a box
        if tried is not None:
            tried.append(f"({x:.0f},{y:.0f}) ncc {ncc:.2f} match {score:.2f}")
        if score >= accept:
            return QuickHit(box, score, ncc)  # type: ignore[arg-type]  # not weak: a box
    return None


def refind_near(
    image: np.ndarray, box: Box, appearance: np.ndarray, *, min_ncc: float = REFIND_NCC
) -> tuple[float, Box] | None:
    """The target beside where a tracker just failed: the anchor placed within one target size of `box`.

    No DINO, no SAM: masked NCC over a window of three target sizes (13 rotations), of the anchor at its
    own size and resized to `box` (the target's size may have changed since the anchor was taken): 11-14 ms
    for a 36 px anchor on the 2-core dev machine (bench_track.py), paid on the fast path only on a frame
    whose tracker step failed. On rendered frames the sim's ground robot correlates 0.88-0.97 with its
    anchor, the grass three box widths away 0.42-0.60; but the best placement over a whole peak window
    of grass reached 0.82 live (quick_find's misses in gcs.log), so a re-find is only a lead: the
    session has the next check verify it.

    Args:
        image: HxWx3 uint8 RGB (or HxW grey) frame.
        box: XYXY pixels, the tracker's last good box.
        appearance: (h, w) uint8 grey anchor crop.
        min_ncc: least correlation to accept.

    Returns:
        (ncc, box of `box`'s size centred where the anchor fits best), or None.
    """
    img, (h, w) = grey(image), appearance.shape
    size = (max(MIN_SIDE_PX, round(box.x1 - box.x0)), max(MIN_SIDE_PX, round(box.y1 - box.y0)))
    templates = [appearance] if abs(size[0] / w - 1) < 0.1 and abs(size[1] / h - 1) < 0.1 else [
        appearance, cv2.resize(appearance, size, interpolation=cv2.INTER_AREA)
    ]  # fmt: skip
    tries = [_place(img, _prepare(t, MATCH_SIDE_PX), box.center) for t in templates]
    placed = max((p for p in tries if p is not None), key=lambda p: p[0], default=None)
    if placed is None or placed[0] < min_ncc:
        return None
    ncc, at = placed
    (cx, cy), hw, hh = at.center, (box.x1 - box.x0) / 2.0, (box.y1 - box.y0) / 2.0
    return ncc, Box(cx - hw, cy - hh, cx + hw, cy + hh)


def _place(img: np.ndarray, tpl: _Prepared, xy: tuple[float, float]) -> tuple[float, Box] | None:
    """Best placement (ncc, box) of a prepared template within one target size of the peak at xy (pixels)
    on the grey frame `img`, None when the window cannot hold it."""
    th, tw = tpl.shape
    height, width = img.shape
    if min(th, tw) < MIN_SIDE_PX or th >= height or tw >= width:
        return None
    x, y = xy  # the peak cell lies somewhere on the target: look one target size around it
    x0, y0 = int(max(0, x - 1.5 * tw)), int(max(0, y - 1.5 * th))
    x1, y1 = int(min(width, x + 1.5 * tw)), int(min(height, y + 1.5 * th))
    if x1 - x0 <= tw or y1 - y0 <= th:
        return None
    window, k = img[y0:y1, x0:x1], tpl.k
    if k < 1.0:
        window = cv2.resize(window, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    ncc, (dx, dy) = _best_match(window, tpl)
    dx, dy = round(dx / k), round(dy / k)
    return ncc, Box(float(x0 + dx), float(y0 + dy), float(x0 + dx + tw), float(y0 + dy + th))
