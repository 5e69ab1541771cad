"""Optics and readout of a real camera in motion: motion blur over the exposure and rolling-shutter skew.

Both work from two camera poses a frame apart and the ground-plane homography (sim.camera): the image
motion of a ground point between the frames, scaled to the exposure (blur) or to a row's readout delay
(skew). Frames and pixels as in sim.camera (OpenCV pixels, x right, y down; local NED metres).

Motion blur: the image is smeared along the vehicle's image motion during the exposure, tile by tile
(3x3 tiles, each with its own line kernel: rotation and tilt make the motion differ across the image);
each moving element (target, distractors) is smeared again along its own motion plus the vehicle's, over
its footprint. Rolling shutter: row y is read `readout_s * (y / (H - 1) - 1/2)` after the centre row, so
each row sees the ground through the camera of that instant (a per-row homography, in 24 bands).
Element motion during the readout is not modelled (a target at 1.5 m/s moves < 3 px in 25 ms at 5 m).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim.camera import CameraPose, PinholeCamera
from sim.world import Quad

MAX_KERNEL_PX = 11  # blur kernel side cap, px: 13 and more cost cv2.filter2D 5-10x more (0.5 -> 3-18 ms)
TILES = 3  # blur tiles per image side
RS_BANDS = 24  # rolling-shutter bands, each warped by its centre row's homography


def line_kernel(motion_px: np.ndarray) -> np.ndarray | None:
    """A normalised line kernel (k x k float32, k odd) for an image motion (dx, dy) px, or None below 1 px.

    Lengths above MAX_KERNEL_PX - 1 are drawn at that length.
    """
    length = float(np.hypot(*motion_px))
    if length < 1.0:
        return None
    k = min(MAX_KERNEL_PX, 2 * math.ceil(length / 2.0) + 1)
    kernel = np.zeros((k, k), np.float32)
    half = np.asarray(motion_px, np.float64) / length * min(length, k - 1) / 2.0
    c = (k - 1) / 2.0
    p0 = (round((c - half[0]) * 16), round((c - half[1]) * 16))
    p1 = (round((c + half[0]) * 16), round((c + half[1]) * 16))
    cv2.line(kernel, p0, p1, 1.0, 1, cv2.LINE_AA, 4)
    return kernel / kernel.sum()


def ground_motion(
    camera: PinholeCamera, now: CameraPose, before: CameraPose, pixels: np.ndarray
) -> np.ndarray:
    """Image motion (Nx2 px) of the ground points seen at Nx2 `pixels` now, from where they were `before`.

    Points whose ray misses the ground (sky) get zero motion.
    """
    g, ok = camera.back_project(now, pixels)
    was, z = camera.project(before, g)
    motion = np.asarray(pixels, np.float64) - was
    return np.where((ok & (z > 0.01))[:, None], motion, 0.0)


class MotionBlur:
    """Smears a frame along the image motion during the exposure.

    Args:
        camera: the camera (its size sets the tiles).
    """

    def __init__(self, camera: PinholeCamera) -> None:
        self.camera = camera
        w, h = camera.width, camera.height
        self._xs = np.linspace(0, w, TILES + 1).round().astype(int)
        self._ys = np.linspace(0, h, TILES + 1).round().astype(int)
        cx, cy = (self._xs[:-1] + self._xs[1:]) / 2.0, (self._ys[:-1] + self._ys[1:]) / 2.0
        self._centres = np.array([[x, y] for y in cy for x in cx], np.float64)

    def apply(
        self,
        img: np.ndarray,
        now: CameraPose,
        before: CameraPose,
        frame_dt_s: float,
        exposure_s: float,
        elements: list[tuple[Quad, Quad]],
    ) -> np.ndarray:
        """The blurred frame (same shape and dtype as img; img is not changed).

        Args:
            img: HxW or HxWx3 uint8, the sharp frame at pose `now`.
            now, before: the camera poses of this frame and of the previous one, frame_dt_s apart.
            exposure_s: this frame's exposure time, s.
            elements: (quad now, quad exposure_s earlier) of each moving element, for its own blur.
        """
        if frame_dt_s <= 0.0 or exposure_s <= 0.0:
            return img
        scale = exposure_s / frame_dt_s
        motion = ground_motion(self.camera, now, before, self._centres) * scale
        out = self._blur_tiles(img, motion)
        for quad_now, quad_then in elements:
            self._blur_element(img, out, now, quad_now, quad_then, motion)
        return out

    def _blur_tiles(self, img: np.ndarray, motion: np.ndarray) -> np.ndarray:
        if np.ptp(motion, axis=0).max() < 1.0:  # one kernel fits the whole image
            kernel = line_kernel(motion.mean(axis=0))
            return img if kernel is None else cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)
        out = img.copy()
        pad = MAX_KERNEL_PX // 2 + 1
        h, w = img.shape[:2]
        for i, m in enumerate(motion):
            kernel = line_kernel(m)
            if kernel is None:
                continue
            r, c = divmod(i, TILES)
            y0, y1, x0, x1 = self._ys[r], self._ys[r + 1], self._xs[c], self._xs[c + 1]
            py0, py1, px0, px1 = max(0, y0 - pad), min(h, y1 + pad), max(0, x0 - pad), min(w, x1 + pad)
            blurred = cv2.filter2D(img[py0:py1, px0:px1], -1, kernel, borderType=cv2.BORDER_REFLECT)
            out[y0:y1, x0:x1] = blurred[y0 - py0 : y1 - py0, x0 - px0 : x1 - px0]
        return out

    def _blur_element(
        self, img: np.ndarray, out: np.ndarray, pose: CameraPose, now: Quad, then: Quad, ego: np.ndarray
    ) -> None:
        """Re-blur an element's footprint along its own image motion plus the vehicle's, in place in out."""
        cam = self.camera
        uv, z = cam.project(pose, now.corners_ned)
        uv0, z0 = cam.project(pose, then.corners_ned)
        if np.any(z <= 0.01) or np.any(z0 <= 0.01):
            return
        own = uv.mean(axis=0) - uv0.mean(axis=0)
        if float(np.hypot(*own)) < 0.75:  # the tile blur already holds it
            return
        kernel = line_kernel(own + self._ego_at(ego, uv.mean(axis=0)))
        if kernel is None:
            return
        pad = kernel.shape[0] // 2 + 2
        h, w = img.shape[:2]
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - pad, 0)
        x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + pad + 1, [w, h])
        if x1 <= x0 or y1 <= y0:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.round((uv - [x0, y0]) * 16).astype(np.int32), 255, cv2.LINE_AA, 4)
        m = cv2.filter2D(mask, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT) / 255.0
        blurred = cv2.filter2D(img[y0:y1, x0:x1], cv2.CV_32F, kernel, borderType=cv2.BORDER_REFLECT)
        if img.ndim == 3:
            m = m[..., None]
        mixed = m * blurred + (1.0 - m) * out[y0:y1, x0:x1]
        out[y0:y1, x0:x1] = np.clip(mixed + 0.5, 0, 255).astype(np.uint8)

    def _ego_at(self, motion: np.ndarray, point: np.ndarray) -> np.ndarray:
        """The vehicle's blur motion of the tile holding `point` (px)."""
        c = int(np.clip(np.searchsorted(self._xs, point[0], side="right") - 1, 0, TILES - 1))
        r = int(np.clip(np.searchsorted(self._ys, point[1], side="right") - 1, 0, TILES - 1))
        return motion[r * TILES + c]


class RollingShutter:
    """Skews a frame as a rolling shutter reading rows from top to bottom over `readout_s`.

    The frame is warped in RS_BANDS horizontal bands, each by the ground homography of its centre row's
    instant (adjacent bands are readout_s / RS_BANDS apart: under 0.3 px of difference at 200 px/s of
    image motion), which costs one warp of the frame instead of a per-pixel remap.

    Args:
        camera: the camera.
        readout_s: time from the first row to the last, s (the centre row is the frame's time).
    """

    def __init__(self, camera: PinholeCamera, readout_s: float) -> None:
        self.camera, self.readout_s = camera, readout_s
        h = camera.height
        self._edges = np.linspace(0, h, RS_BANDS + 1).round().astype(int)
        centres = (self._edges[:-1] + self._edges[1:] - 1) / 2.0
        self._band_s = readout_s * (centres / (h - 1.0) - 0.5)  # each band's delay after the centre row
        w = camera.width - 1.0
        self._probe = np.array([[0.0, 0.0, 1.0], [w, 0.0, 1.0], [0.0, h - 1.0, 1.0], [w, h - 1.0, 1.0]])

    def apply(self, img: np.ndarray, now: CameraPose, before: CameraPose, frame_dt_s: float) -> np.ndarray:
        """The skewed frame (img unchanged; returned as is when no corner moves by 0.25 px or more)."""
        if self.readout_s <= 0.0 or frame_dt_s <= 0.0 or now.C[2] >= -0.05:
            return img
        h_now = self.camera.plane_homography(now)
        h_dot = (h_now - self.camera.plane_homography(before)) / frame_dt_s
        rows = h_now[None] + self._band_s[:, None, None] * h_dot[None]  # ground -> pixel at a band's time
        try:
            back = h_now[None] @ np.linalg.inv(rows)  # pixel at a band's time -> pixel at the frame's time
        except np.linalg.LinAlgError:
            return img
        ends = np.stack([back[0] @ self._probe[:2].T, back[-1] @ self._probe[2:].T])  # 2 x 3 x 2
        moved = ends[:, :2] / ends[:, 2:3] - np.stack([self._probe[:2, :2].T, self._probe[2:, :2].T])
        if np.abs(moved).max() < 0.25:
            return img
        out = np.empty_like(img)
        w = self.camera.width
        for k, m in enumerate(back):
            y0, y1 = self._edges[k], self._edges[k + 1]
            band = m @ np.array([[1.0, 0.0, 0.0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])  # band-local dst -> src
            cv2.warpPerspective(img, band, (w, y1 - y0), out[y0:y1], cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                cv2.BORDER_REPLICATE)  # fmt: skip
        return out
