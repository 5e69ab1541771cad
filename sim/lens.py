"""Radial lens distortion: what a real lens does to the pinhole render, and the same mapping for the truth.

Brown's radial model on the pinhole camera's normalised coordinates (x, y) = ((u - cx) / f, (v - cy) / f):
a ray that the pinhole would image at (x, y) lands at (x, y) * (1 + k1 r^2 + k2 r^4), r^2 = x^2 + y^2.
k1 < 0 is barrel distortion (a wide-angle lens: straight lines bow outwards, the corners see more), k1 > 0
pincushion. The centre's focal length stays the camera's (its hfov holds at the image centre).

Barrel distortion shows rays from beyond the pinhole frame in the corners, so the scene is rendered on a
canvas `margin_px` larger on every side (same focal length, same centre) and remapped to the camera's
size. Pixels: OpenCV's, x right, y down, on the camera's image (the canvas's are shifted by margin_px).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from sim.camera import PinholeCamera, projected_box

_EDGE_SAMPLES = 8  # points per polygon edge distorted for a truth box (edges bow under distortion)


class Lens:
    """Radial distortion of `camera` (see the module docstring).

    Args:
        camera: the camera whose pinhole image is distorted.
        k1, k2: the radial coefficients (dimensionless, on normalised coordinates).

    Attributes:
        canvas: the pinhole camera the scene is rendered with before `apply` (margin_px larger each side).
        margin_px: how far beyond the camera's frame the distorted image reaches for its pixels.
    """

    def __init__(self, camera: PinholeCamera, k1: float, k2: float = 0.0) -> None:
        self.camera, self.k1, self.k2 = camera, float(k1), float(k2)
        w, h = camera.width, camera.height
        self._f, self._c = float(camera.K[0, 0]), camera.K[:2, 2].astype(np.float64)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        src = self.undistort(np.stack([xs.ravel(), ys.ravel()], axis=1))  # each output pixel's pinhole point
        over = np.maximum.reduce([-src[:, 0], -src[:, 1], src[:, 0] - (w - 1), src[:, 1] - (h - 1)])
        self.margin_px = max(0, math.ceil(float(over.max()))) + 1
        m = self.margin_px
        spec = camera.spec.model_copy(
            update={
                "width": w + 2 * m,
                "height": h + 2 * m,
                "hfov_deg": math.degrees(2.0 * math.atan((w + 2 * m) / 2.0 / self._f)),
            }
        )
        self.canvas = PinholeCamera(spec)
        mx = (src[:, 0] + m).reshape(h, w).astype(np.float32)
        my = (src[:, 1] + m).reshape(h, w).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)

    def distort(self, uv: np.ndarray) -> np.ndarray:
        """Nx2 pinhole pixels -> where the lens images them (Nx2 pixels, same frame)."""
        p = (np.asarray(uv, np.float64).reshape(-1, 2) - self._c) / self._f
        r2 = np.sum(p * p, axis=1, keepdims=True)
        return p * (1.0 + self.k1 * r2 + self.k2 * r2 * r2) * self._f + self._c

    def undistort(self, uv: np.ndarray, iterations: int = 8) -> np.ndarray:
        """Nx2 distorted pixels -> the pinhole pixels the lens imaged there (fixed-point inversion)."""
        d = (np.asarray(uv, np.float64).reshape(-1, 2) - self._c) / self._f
        p = d.copy()
        for _ in range(iterations):
            r2 = np.sum(p * p, axis=1, keepdims=True)
            p = d / (1.0 + self.k1 * r2 + self.k2 * r2 * r2)
        return p * self._f + self._c

    def apply(self, canvas_img: np.ndarray) -> np.ndarray:
        """The canvas render (canvas-sized HxW or HxWx3, any dtype cv2.remap takes) seen through the lens:
        the camera's size."""
        return cv2.remap(
            canvas_img, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def box(self, polygon_uv: np.ndarray) -> tuple[float, float, float, float] | None:
        """The distorted image's XYXY box of a convex pinhole polygon (Nx2 pixels), clipped to the frame;
        None when it misses the frame."""
        poly = np.asarray(polygon_uv, np.float64).reshape(-1, 2)
        s = np.linspace(0.0, 1.0, _EDGE_SAMPLES, endpoint=False)[:, None, None]
        edges = poly[None, :, :] + s * (np.roll(poly, -1, axis=0) - poly)[None, :, :]
        return projected_box(self.distort(edges.reshape(-1, 2)), self.camera.width, self.camera.height)
