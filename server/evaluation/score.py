"""Scores of a follow: DTW between the drone's and the target's horizontal trajectories."""

from __future__ import annotations

import numpy as np

from server.evaluation.dtw import dtw
from server.evaluation.resample import align_trajectories


def follow_dtw(
    t: np.ndarray,
    drone_ned: np.ndarray,
    target_ned: np.ndarray,
    *,
    rate_hz: float = 10.0,
    plane: str = "xy",
    backend: str = "auto",
) -> dict[str, float] | None:
    """Mean DTW (m) and DTW distance (m) of drone vs target sampled on one clock t (s); None if < 2 samples.

    Args:
        t: (n,) seconds. drone_ned, target_ned: (n, 3) NED metres.
        backend: DTW backend ("numpy" in the live GCS: numba's first compile would hold the GIL).
    """
    if len(t) < 2:
        return None
    _, a, b = align_trajectories(t, drone_ned, t, target_ned, rate_hz=rate_hz, plane=plane)
    if len(a) < 2:
        return None
    res = dtw(a, b, backend=backend)
    return {"mean_m": res.mean_distance, "distance_m": res.distance, "samples": float(len(a))}
