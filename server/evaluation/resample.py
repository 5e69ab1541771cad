"""Trajectories recorded on different clocks, brought onto one clock and one comparison plane for DTW.

Conventions:
- Times are seconds on one shared time base (e.g. the GCS's monotonic clock), float64.
- Positions are (n, 3) float64 metres in the local NED frame (x north, y east, z down); the comparison
  plane "xy" is the horizontal one (the drone follows at altitude), "xyz" is full 3-D.
- Samples are sorted by time first; samples with equal timestamps are merged into their mean (a repeated
  telemetry message is the same sample). Interpolation is linear and never extrapolates: times outside
  the data's span are dropped (``resample`` returns the times it kept).
"""

from __future__ import annotations

import numpy as np

PLANES = ("xy", "xyz")


class TrajectoryInputError(ValueError):
    """A trajectory is malformed: wrong shape, non-finite values, too few samples, or no time overlap."""


def sort_samples(t: np.ndarray, xyz: np.ndarray, name: str = "trajectory") -> tuple[np.ndarray, np.ndarray]:
    """Validate, sort by time and merge equal timestamps (mean of their positions).

    Args:
        t: (n,) timestamps, seconds.
        xyz: (n, d) positions (or (n,) for d = 1).
        name: how errors name this trajectory.

    Returns:
        (k,) strictly increasing times and (k, d) positions, k <= n.

    Raises:
        TrajectoryInputError: on empty, mismatched or non-finite input.
    """
    t = _as_finite(t, f"{name} times")
    xyz = _as_finite(xyz, f"{name} positions")
    if t.ndim != 1 or len(t) == 0:
        raise TrajectoryInputError(f"{name} times must be a non-empty (n,) array, got shape {t.shape}")
    if xyz.ndim == 1:
        xyz = xyz[:, None]
    if xyz.ndim != 2 or len(xyz) != len(t):
        raise TrajectoryInputError(f"{name} positions must be ({len(t)}, d) like its times, got {xyz.shape}")
    order = np.argsort(t, kind="stable")
    t, xyz = t[order], xyz[order]
    uniq, start, counts = np.unique(t, return_index=True, return_counts=True)
    if len(uniq) == len(t):
        return t, xyz
    return uniq, np.add.reduceat(xyz, start, axis=0) / counts[:, None]


def resample(t: np.ndarray, xyz: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of a trajectory at new times, without extrapolation.

    Args:
        t: (n,) sample times, seconds, any order (sorted and merged as in ``sort_samples``).
        xyz: (n, d) positions at those times (metres), or (n,).
        t_new: (k,) query times, seconds.

    Returns:
        (t_kept, values): the query times inside [min(t), max(t)] in their given order, and the (len(t_kept),
        d) interpolated positions there. Query times outside the data's span are dropped.

    Raises:
        TrajectoryInputError: on malformed input (see ``sort_samples``) or non-finite query times.
    """
    ts, xs = sort_samples(t, xyz)
    t_new = _as_finite(t_new, "query times")
    if t_new.ndim != 1:
        raise TrajectoryInputError(f"query times must be (k,), got shape {t_new.shape}")
    kept = t_new[(t_new >= ts[0]) & (t_new <= ts[-1])]
    values = np.column_stack([np.interp(kept, ts, xs[:, k]) for k in range(xs.shape[1])])
    return kept, values.reshape(len(kept), xs.shape[1])


def common_clock(t_a: np.ndarray, t_b: np.ndarray, rate_hz: float) -> np.ndarray:
    """Evenly spaced times over the span both trajectories cover.

    Args:
        t_a: (n,) times of trajectory a, seconds (any order).
        t_b: (m,) times of trajectory b, seconds.
        rate_hz: samples per second of the common clock, > 0.

    Returns:
        (k,) times ``start + i / rate_hz`` from the overlap's start up to its end (inclusive when it
        falls on the grid), k >= 1.

    Raises:
        TrajectoryInputError: on empty or non-finite times, a bad rate, or no overlap.
    """
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise TrajectoryInputError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    a, b = _as_finite(t_a, "a times"), _as_finite(t_b, "b times")
    if a.size == 0 or b.size == 0:
        raise TrajectoryInputError("both trajectories need at least one timestamp")
    start, end = max(a.min(), b.min()), min(a.max(), b.max())
    if end < start:
        raise TrajectoryInputError(
            f"trajectories do not overlap in time: a spans [{a.min():.3f}, {a.max():.3f}] s, "
            f"b spans [{b.min():.3f}, {b.max():.3f}] s"
        )
    count = int(np.floor((end - start) * rate_hz * (1 + 1e-12))) + 1
    return np.minimum(start + np.arange(count) / rate_hz, end)


def project(xyz: np.ndarray, plane: str = "xy") -> np.ndarray:
    """The comparison plane of NED positions.

    Args:
        xyz: (n, 3) positions, metres, local NED.
        plane: "xy" (horizontal north-east, the default) or "xyz" (3-D).

    Returns:
        (n, 2) or (n, 3) float64 positions (a copy).

    Raises:
        TrajectoryInputError: on an unknown plane or positions that are not (n, 3).
    """
    if plane not in PLANES:
        raise TrajectoryInputError(f"plane must be one of {PLANES}, got {plane!r}")
    arr = np.asarray(xyz, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise TrajectoryInputError(f"positions must be (n, 3) NED metres, got shape {arr.shape}")
    return arr[:, :2].copy() if plane == "xy" else arr.copy()


def align_trajectories(
    t_a: np.ndarray, a: np.ndarray, t_b: np.ndarray, b: np.ndarray, rate_hz: float = 10.0, plane: str = "xy"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two trajectories on their common clock and comparison plane, ready for DTW.

    Args:
        t_a: (n,) times of a (e.g. the drone), seconds. a: (n, 3) NED positions, metres.
        t_b: (m,) times of b (e.g. the target), seconds. b: (m, 3) NED positions, metres.
        rate_hz: the common clock's rate (default 10 Hz).
        plane: "xy" (default) or "xyz", see ``project``.

    Returns:
        (t, a', b'): (k,) common times over the overlap, and (k, 2) or (k, 3) positions of a and b there.

    Raises:
        TrajectoryInputError: on malformed input, an unknown plane, or no time overlap.
    """
    ta, xa = sort_samples(t_a, project(a, plane), "a")
    tb, xb = sort_samples(t_b, project(b, plane), "b")
    t = common_clock(ta, tb, rate_hz)
    _, ra = resample(ta, xa, t)
    _, rb = resample(tb, xb, t)
    return t, ra, rb


def _as_finite(x: np.ndarray, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TrajectoryInputError(f"{name} are not numeric: {exc}") from None
    bad = ~np.isfinite(arr)
    if bad.any():
        index = tuple(int(k) for k in np.argwhere(bad)[0])
        raise TrajectoryInputError(f"{name} at index {index} is {arr[index]}; values must be finite")
    return arr
