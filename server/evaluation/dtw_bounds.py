"""The pieces of server.evaluation.dtw's exact pruning that stand alone: the point-to-point cost, the DP
over a monotone band of cells (the upper bound's refinement), block means (its coarse DTW) and the lower
bound of the cost still to come after each row. Units: those of the inputs (metres for trajectories).
"""

from __future__ import annotations

import numpy as np


def dist(p: np.ndarray, q: np.ndarray, flat: bool) -> np.ndarray:
    """Euclidean distances between points p and q (broadcast).

    ``flat``: points are complex or real scalars (d <= 2, see _check_pair); else the last axis holds d reals.
    """
    if flat:
        return np.abs(p - q)
    return np.sqrt(np.square(p - q).sum(axis=-1))


def skewed_band_dp(a: np.ndarray, b: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray) -> float:
    """D[n-1, m-1] over the cells col_lo[i] <= j <= col_hi[i] only (a connected, monotone band).

    Costs and prefix sums of the whole band are computed at once, in skewed coordinates k = j - col_lo[i],
    so each row is five vector operations.
    """
    n, m, flat = len(a), len(b), b.ndim == 1
    width = int(np.max(col_hi - col_lo)) + 1
    cols = col_lo[:, None] + np.arange(width)
    outside = cols > col_hi[:, None]
    cost = dist(b[np.minimum(cols, m - 1)], a[:, None] if flat else a[:, None, :], flat)
    cost[outside] = 0.0  # never on a path: those cells are set to inf below, after the chain
    incl = np.cumsum(cost, axis=1)
    excl = incl - cost
    lengths = (col_hi - col_lo + 1).tolist()
    shifts = np.diff(col_lo, prepend=0).tolist()
    prev = np.full(2 * width + 2, np.inf)  # prev[1 + k] = D[i-1, col_lo[i-1] + k], prev[0] = D[i-1, lo - 1]
    prev[0] = 0.0  # row -1: D[-1, -1] = 0
    for i in range(n):
        s = shifts[i]
        t = np.minimum(prev[s : s + width], prev[s + 1 : s + width + 1])
        t -= excl[i]
        np.minimum.accumulate(t, out=t)
        t += incl[i]
        t[lengths[i] :] = np.inf
        prev[0] = np.inf
        prev[1 : width + 1] = t
    return float(prev[m - int(col_lo[-1])])


def coarsen(x: np.ndarray, f: int) -> np.ndarray:
    """Means of consecutive blocks of f samples along axis 0 (the last block may be shorter)."""
    if f == 1:
        return x
    starts = np.arange(0, len(x), f)
    counts = np.diff(np.append(starts, len(x)))
    sums = np.add.reduceat(x, starts, axis=0)
    return sums / (counts if x.ndim == 1 else counts[:, None])


def rest_lower_bound(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """R[i] = sum over rows i' > i of min_j |a[i'] - b[j]|: every later row is visited at least once."""
    pa = np.column_stack([a.real, a.imag]) if np.iscomplexobj(a) else a.reshape(len(a), -1)
    pb = np.column_stack([b.real, b.imag]) if np.iscomplexobj(b) else b.reshape(len(b), -1)
    try:
        from scipy.spatial import cKDTree  # scipy comes with scikit-image
    except ImportError:
        return np.zeros(len(a))  # no bound: pruning by the upper bound alone, still exact
    nearest, _ = cKDTree(pb).query(pa)
    rest = np.cumsum(nearest[::-1])[::-1]
    return np.append(rest[1:], 0.0)
