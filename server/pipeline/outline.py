"""The least-area rectangle around an object's pixels, as four corners in a picture's turning order.

Pixels: x right, y down.
"""

from __future__ import annotations

import cv2
import numpy as np


def outline_corners(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(4, 2) float32 corners of the least-area rectangle around the pixels (xs, ys), in the turning order
    of a picture's TL, TR, BR, BL: a tilted object's own outline, which its axis-aligned box would enlarge
    by the tilt (a square turned 20 deg: 1.28x a side, and 1.28x again once a homography turns it back).

    Args:
        xs, ys: (N,) pixel columns and rows of the object (N >= 1).
    """
    (cx, cy), (w, h), angle = cv2.minAreaRect(np.stack([xs, ys], 1).astype(np.float32))
    quad = cv2.boxPoints(((cx + 0.5, cy + 0.5), (w + 1.0, h + 1.0), angle))  # pixel centres -> extents
    centre = quad.mean(axis=0)
    return quad[np.argsort(np.arctan2(quad[:, 1] - centre[1], quad[:, 0] - centre[0]))].astype(np.float32)
