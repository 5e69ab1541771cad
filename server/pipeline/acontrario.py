"""A-contrario significance of a homography fitted to tentative matches (ORSA).

Null hypothesis: the object is absent, so each tentative match's frame point is a frame keypoint drawn at
random. A match then agrees with a homography (lands within r px of the point it predicts) with probability
`alpha`; k of n matches agreeing with a homography that RANSAC chose among the (n - 4) C(n, k) C(k, 4)
ways to pick a minimal sample and an inlier set has the number of false alarms
NFA = (n - 4) C(n, k) C(k, 4) alpha^(k - 4) (Moisan & Stival, IJCV 2004; Moisan, Moulon & Monasse, IPOL
2012): a bound on the expected number of placements this good that chance produces in an absent-object
frame. Counting keypoints near the predicted points, rather than the uniform pi r^2 / area, is conservative
where keypoints cluster (texture), which is where chance matches land.
"""

from __future__ import annotations

import math

import numpy as np


def chance_alpha(hom: np.ndarray, src: np.ndarray, pts_f: np.ndarray, r: float, area: float) -> float:
    """Chance that a random frame keypoint lies within r px of where the homography sends an inlier.

    Args:
        hom: (3, 3) template px -> frame px (the frame as matched, possibly downscaled).
        src: (k, 2) the inliers' template points.
        pts_f: (N, 2) all frame keypoints, frame px.
        r: inlier radius, px.
        area: the searched frame area, px^2.

    Returns:
        The share of frame keypoints within r of the predicted points, averaged over the inliers, never
        below the uniform-area value pi r^2 / area, at most 1.
    """
    p = np.c_[src, np.ones(len(src))] @ hom.T
    pred = p[:, :2] / p[:, 2:3]
    d2 = ((pred[:, None, :] - pts_f[None, :, :]) ** 2).sum(axis=2)
    near = float(np.mean((d2 < r * r).sum(axis=1))) / max(1, len(pts_f))
    return min(1.0, max(near, math.pi * r * r / area))


def nfa(n: int, k: int, alpha: float) -> float:
    """ORSA's number of false alarms of k >= 5 inliers among n matches (module docstring)."""
    if alpha >= 1.0:
        return float(n)
    log_nfa = math.log(n - 4) + _log_comb(n, k) + _log_comb(k, 4) + (k - 4) * math.log(alpha)
    return math.exp(min(log_nfa, 50.0))


def _log_comb(n: int, k: int) -> float:
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
