"""Geometric evidence for template queries: local features, ratio test, RANSAC homography, a-contrario score.

A rigid, textured object photographed once (the template) is found in a frame by its local features:
keypoints (OpenCV SIFT; ORB where SIFT is missing or too slow) matched with Lowe's ratio test, a homography
fitted by RANSAC (USAC MAGSAC++ where OpenCV has it), and sanity checks on the projected template. The
expensive step (the template's keypoints) is returned as a `TemplateFeatures` object and kept by the caller,
like `SamPredictor.set_image`; `GeometryMatcher.match` is the cheap repeated step (template_match.confirm
checks one candidate box with it).

What the confidence means (server.pipeline.acontrario, the a-contrario model of ORSA): under the null
hypothesis "the object is absent", NFA bounds the expected number of placements with as many agreeing
matches as this one that chance alone produces in a frame; `confidence = max(0, 1 - NFA)` is then a lower
bound on the probability that the match is not chance.

Pixels: x right, y down. Images are HxWx3 uint8 RGB. Homographies map template pixels to frame pixels.
"""

from __future__ import annotations

import logging
import math
import time

import cv2
import numpy as np

from server.pipeline import acontrario
from server.pipeline.geometry_types import GeoMatch, KeySet, TemplateFeatures
from server.pipeline.outline import outline_corners
from server.pipeline.types import Box

log = logging.getLogger(__name__)

__all__ = ["METHODS", "GeoMatch", "GeometryMatcher", "KeySet", "TemplateFeatures"]

METHODS = ("auto", "sift", "orb")
# RANSAC flavour: MAGSAC++ (OpenCV >= 4.5) is more accurate at a given threshold than plain RANSAC.
_RANSAC = getattr(cv2, "USAC_MAGSAC", cv2.RANSAC)
# Descriptor distance norms per method.
_NORMS = {"sift": cv2.NORM_L2, "orb": cv2.NORM_HAMMING}


class GeometryMatcher:
    """Finds a template's picture in frames by local features and a homography.

    Not thread-safe (OpenCV detectors are kept on the instance). In "auto" mode it matches with SIFT and
    switches to ORB once two SIFT frame extractions in a row took over their budget (one alone may be the
    first call's set-up, or a moment's load; `reset()` goes back to SIFT). The budget is `budget_ratio`
    times the model pass the caller last reported with `pace()` (both wall times on the same machine under
    the same load, so a busy machine slows both alike); before a first report there is none.
    """

    def __init__(
        self,
        *,
        method: str = "auto",
        max_side_px: int = 800,
        template_max_side_px: int = 640,
        ratio: float = 0.75,
        reproj_px: float = 4.0,
        max_keypoints: int = 3000,
        budget_ratio: float = 1.0,
        max_anisotropy: float = 4.0,
        max_depth_ratio: float = 2.0,
        min_side_px: float = 12.0,
        accept: float = 0.99,
    ) -> None:
        """Args:
        method: "auto" (SIFT, ORB when SIFT is missing or too slow), "sift" or "orb".
        max_side_px: frames (or their region of interest) are downscaled to this long side first: bounds the
            keypoint cost (SIFT's grows with the pixel count).
        template_max_side_px: the same for templates.
        ratio: Lowe's ratio test, best / second-best descriptor distance (0.75: Lowe 2004 drops 90 % of
            false matches and 5 % of correct ones at 0.8).
        reproj_px: a match is an inlier when the homography puts its template point within this many pixels
            of its frame point, in the downscaled frame (keypoint localisation error plus a little
            non-planarity).
        max_keypoints: most keypoints kept per picture (the strongest).
        budget_ratio: "auto": SIFT's budget on a frame in units of the last model pass (`pace`); two
            extractions in a row over it switch to ORB (1.0: the keypoints may at most double the cost of a
            search that also runs the model).
        max_anisotropy: largest ratio of the homography's local stretch in two directions at the object's
            centre (a planar face seen 75 deg off-axis is foreshortened by cos 75 = 0.26, about 1/4).
        max_depth_ratio: largest ratio of the homography's local scale between two of the object's corners
            (scale goes as 1 / depth: the far side of the object at most twice as far as the near side;
            graf1 -> graf3, a whole wall seen 40 deg off-axis, is well inside).
        min_side_px: the projected object's sides must be at least this long (smaller, too few keypoints
            could lie on it to tell it from chance).
        accept: least confidence `accepted` takes (0.99: NFA <= 0.01, fewer than one chance match this good
            per hundred absent-object frames).
        """
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if not 0.0 < ratio < 1.0:
            raise ValueError(f"ratio must be in (0, 1), got {ratio}")
        has_sift = hasattr(cv2, "SIFT_create")
        if method == "sift" and not has_sift:
            raise ValueError("method 'sift' needs OpenCV >= 4.4 (cv2.SIFT_create is missing)")
        self.method = method
        self.max_side_px = int(max_side_px)
        self.template_max_side_px = int(template_max_side_px)
        self.ratio = float(ratio)
        self.reproj_px = float(reproj_px)
        self.max_keypoints = int(max_keypoints)
        self.budget_ratio = float(budget_ratio)
        self._model_ms: float | None = None  # the caller's last model pass on a frame (pace), wall ms
        self.max_anisotropy = float(max_anisotropy)
        self.max_depth_ratio = float(max_depth_ratio)
        self.min_side_px = float(min_side_px)
        self.accept = float(accept)
        self._detectors: dict[str, cv2.Feature2D] = {}
        if has_sift and method in ("auto", "sift"):
            self._detectors["sift"] = cv2.SIFT.create(nfeatures=self.max_keypoints)
        if method in ("auto", "orb") or not has_sift:
            self._detectors["orb"] = cv2.ORB.create(nfeatures=self.max_keypoints)
        self._current = "sift" if "sift" in self._detectors else "orb"
        self._slow_sift = 0  # SIFT frame extractions in a row over their budget

    @property
    def current_method(self) -> str:
        """The method the next `match` uses."""
        return self._current

    @property
    def budget_ms(self) -> float | None:
        """SIFT's budget on a frame now (ms, wall), None before a first `pace`."""
        return None if self._model_ms is None else self.budget_ratio * self._model_ms

    def pace(self, model_ms: float) -> None:
        """The caller's model pass on a frame (e.g. DINO's features) took `model_ms` (wall ms): SIFT's
        budget is measured against it from now on."""
        if math.isfinite(model_ms) and model_ms > 0.0:
            self._model_ms = float(model_ms)

    def reset(self) -> None:
        """Go back to the first method ("auto": SIFT again, its slow extractions forgotten)."""
        self._current, self._slow_sift = ("sift" if "sift" in self._detectors else "orb"), 0

    def features(self, image: np.ndarray, mask: np.ndarray | None = None) -> TemplateFeatures:
        """The template's keypoints for every method this matcher may use (the expensive, once-only step).

        Args:
            image: HxWx3 uint8 RGB template picture.
            mask: optional HxW bool, the object in the picture: keypoints only on it, its outline the corners.

        Raises:
            ValueError: not an HxWx3 uint8 image, or a mask of another size.
        """
        _check_image(image, "template")
        t0 = time.perf_counter()
        h, w = image.shape[:2]
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float32)
        m8 = None
        if mask is not None:
            if mask.shape != (h, w):
                raise ValueError(f"template mask is {mask.shape}, the picture {h}x{w}")
            ys, xs = np.nonzero(mask)
            if xs.size:
                corners, m8 = outline_corners(xs, ys), mask.astype(np.uint8) * 255
        sets = {name: self._keys(name, image, m8, self.template_max_side_px) for name in self._detectors}
        return TemplateFeatures((w, h), corners, sets, (time.perf_counter() - t0) * 1e3)

    def match(self, template: TemplateFeatures, image: np.ndarray, roi: Box | None = None) -> GeoMatch | None:
        """The template's best geometrically plausible placement in a frame, whatever its confidence.

        Args:
            template: from `features`.
            image: HxWx3 uint8 RGB frame.
            roi: optional XYXY pixel region to search (clipped to the frame); the whole frame by default.

        Returns:
            The placement, or None when no homography passes the sanity checks (too few matches, a
            degenerate, mirrored, non-convex, tiny or wildly stretched quad). Check `accepted(result)`.

        Raises:
            ValueError: not an HxWx3 uint8 image.
        """
        _check_image(image, "frame")
        t0 = time.perf_counter()
        method = self._current
        fh, fw = image.shape[:2]
        region = (roi or Box(0, 0, fw, fh)).clipped(fw, fh)
        x0, y0 = int(region.x0), int(region.y0)
        crop = image[y0 : math.ceil(region.y1), x0 : math.ceil(region.x1)]
        if crop.shape[0] < 8 or crop.shape[1] < 8 or template.keypoints(method) < 5:
            return None
        t1 = time.perf_counter()
        scale = min(1.0, self.max_side_px / float(max(crop.shape[:2])))
        frame_keys = self._keys(method, crop, None, self.max_side_px)
        took_ms = (time.perf_counter() - t1) * 1e3
        if self.method == "auto" and method == "sift":
            budget = self.budget_ms
            self._slow_sift = self._slow_sift + 1 if budget is not None and took_ms > budget else 0
            if self._slow_sift >= 2:
                log.debug("SIFT took %.0f ms on a frame, twice over its %.0f ms budget: ORB from now on",
                          took_ms, budget)  # fmt: skip
                self._current = "orb"
        # Work in the downscaled crop's pixels (where reproj_px is measured), report in frame pixels.
        pts_f = frame_keys.points_xy * scale
        area = crop.shape[0] * crop.shape[1] * scale * scale
        found = self._fit(template, template.sets[method], frame_keys, pts_f, area)
        if found is None:
            return None
        h_crop, corners, inl_dst, tentative, nfa = found
        inliers = len(inl_dst)
        back = np.array([[1 / scale, 0, x0], [0, 1 / scale, y0], [0, 0, 1]], np.float64)
        hom = back @ h_crop
        extent = "object" if corners is template.corners_xy else "matched part"
        quad = cv2.perspectiveTransform(corners[None].astype(np.float32), hom)[0].astype(np.float32)
        lo, hi = quad.min(axis=0), quad.max(axis=0)
        box = Box(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])).clipped(fw, fh)
        if box.width < 1 or box.height < 1:
            return None
        p_lo, p_hi = inl_dst.min(axis=0) / scale, inl_dst.max(axis=0) / scale
        part = Box(x0 + float(p_lo[0]), y0 + float(p_lo[1]), x0 + float(p_hi[0]), y0 + float(p_hi[1]))
        conf = max(0.0, 1.0 - nfa)
        ms = (time.perf_counter() - t0) * 1e3
        ratio = inliers / tentative
        return GeoMatch(quad, box, hom, inliers, tentative, ratio, nfa, conf, method, ms, part, extent)

    def accepted(self, result: GeoMatch | None) -> bool:
        """Whether a match is convincing: its confidence reaches `accept`."""
        return result is not None and result.confidence >= self.accept

    # ---- internals ----------------------------------------------------------------------------------

    def _keys(self, method: str, image: np.ndarray, mask8: np.ndarray | None, max_side: int) -> KeySet:
        """Keypoints of a picture downscaled to `max_side`, positions in the picture's own pixels."""
        grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        s = min(1.0, max_side / float(max(grey.shape)))
        if s < 1.0:
            size = (max(1, round(grey.shape[1] * s)), max(1, round(grey.shape[0] * s)))
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
            if mask8 is not None:
                mask8 = cv2.resize(mask8, size, interpolation=cv2.INTER_NEAREST)
        kps, desc = self._detectors[method].detectAndCompute(grey, mask8)
        pts = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2) / s
        return KeySet(method, pts, desc if len(kps) else None)

    def _fit(
        self, template: TemplateFeatures, tk: KeySet, fk: KeySet, pts_f: np.ndarray, area: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float] | None:
        """Ratio test + RANSAC + refit + checks -> (H, corners, inlier points, tentative, nfa) or None.

        H maps template px -> crop px; inlier points are (k, 2) crop px.

        corners: the template object's (template.corners_xy itself) when the homography is plausible on
        them, else those of the box of the inliers' template points (the part the homography is measured
        on; a non-planar object's homography holds on one face only). None: no plausible homography.
        """
        pairs = _ratio_matches(tk, fk, self.ratio)
        if pairs.shape[0] < 5:
            return None
        src = tk.points_xy[pairs[:, 0]]
        dst = pts_f[pairs[:, 1]]
        try:
            hom, _ = cv2.findHomography(src, dst, _RANSAC, self.reproj_px, maxIters=2000, confidence=0.999)
        except cv2.error:
            return None  # degenerate samples (all points on a line, repeated points)
        if hom is None:
            return None
        inl = _residuals(hom, src, dst) < self.reproj_px
        if inl.sum() >= 5:
            # Least squares on the inliers: RANSAC's minimal-sample model is noisier than the data allows.
            refit, _ = cv2.findHomography(src[inl], dst[inl], 0)
            if refit is not None and (_residuals(refit, src, dst) < self.reproj_px).sum() >= inl.sum():
                hom = refit
                inl = _residuals(hom, src, dst) < self.reproj_px
        k, n = int(inl.sum()), int(pairs.shape[0])
        if k < 5:
            return None
        lo, hi = src[inl].min(axis=0), src[inl].max(axis=0)
        support = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], dtype=np.float32)
        # Inliers on a line fix only part of a homography: they must span some of the object's area.
        hull = cv2.contourArea(cv2.convexHull(src[inl].astype(np.float32)))
        if hull < 0.01 * _signed_area(template.corners_xy.astype(np.float64)):
            return None
        if not self._plausible(hom, support, area):
            return None
        corners = template.corners_xy if self._plausible(hom, template.corners_xy, area) else support
        alpha = acontrario.chance_alpha(hom, src[inl], pts_f, self.reproj_px, area)
        return hom, corners, dst[inl], n, acontrario.nfa(n, k, alpha)

    def _plausible(self, hom: np.ndarray, corners: np.ndarray, area: float) -> bool:
        """Whether a homography is a possible view of a rigid quad (template px -> crop px)."""
        w = hom[2] @ np.c_[corners, np.ones(4)].T
        if np.any(w <= 1e-9):
            return False  # a corner behind the camera: the quad wraps through infinity
        quad = cv2.perspectiveTransform(corners[None].astype(np.float64), hom)[0]
        if not cv2.isContourConvex(quad.astype(np.float32)) or _signed_area(quad) <= 0:
            return False  # self-crossing or mirrored: no view of a rigid object does that
        sides = np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1)
        # At least a quarter of the object in view: a quad over 4x the searched area is a wild extrapolation.
        if sides.min() < self.min_side_px or _signed_area(quad) > 4.0 * area:
            return False
        centre = corners.mean(axis=0)
        sv = np.linalg.svd(_jacobian(hom, centre), compute_uv=False)
        if sv[1] <= 1e-9 or sv[0] / sv[1] > self.max_anisotropy:
            return False
        scales = [abs(np.linalg.det(_jacobian(hom, c))) ** 0.5 for c in corners]
        # A perspective no object of this size shows; typically a non-planar fit extrapolated.
        return max(scales) <= self.max_depth_ratio * min(scales)


def _check_image(image: np.ndarray, what: str) -> None:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{what} must be an HxWx3 uint8 RGB image")


def _ratio_matches(tk: KeySet, fk: KeySet, ratio: float) -> np.ndarray:
    """(M, 2) int (template index, frame index) pairs passing the ratio test, one per frame keypoint."""
    if tk.descriptors is None or fk.descriptors is None or len(fk) < 2:
        return np.zeros((0, 2), int)
    knn = cv2.BFMatcher(_NORMS[tk.method]).knnMatch(tk.descriptors, fk.descriptors, k=2)
    best: dict[int, tuple[float, int]] = {}
    for pair in knn:
        if len(pair) == 2 and pair[0].distance < ratio * pair[1].distance:
            m = pair[0]
            # Several template points on one frame point would count one piece of evidence several times.
            if m.trainIdx not in best or m.distance < best[m.trainIdx][0]:
                best[m.trainIdx] = (m.distance, m.queryIdx)
    return np.array([(q, t) for t, (_, q) in sorted(best.items())], int).reshape(-1, 2)


def _residuals(hom: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(M,) transfer error |H src - dst| in pixels (inf where a point maps through infinity)."""
    p = np.c_[src, np.ones(len(src))] @ hom.T
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = p[:, :2] / p[:, 2:3]
        err = np.linalg.norm(proj - dst, axis=1)
    return np.where(p[:, 2] > 0, err, np.inf)


def _signed_area(quad: np.ndarray) -> float:
    """Shoelace area of a polygon, positive for the TL, TR, BR, BL order in image axes (y down)."""
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _jacobian(hom: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(2, 2) derivative of the homography's mapping at template point xy."""
    u, v, w = hom @ np.array([float(xy[0]), float(xy[1]), 1.0])
    return (hom[:2, :2] * w - np.outer([u, v], hom[2, :2])) / (w * w)
