"""The GCS's estimate of the target's ground position against the truth (issue 14's eval figure).

Each track.csv row with an estimate (gn, ge: local NED metres from home, server.target_ground) is compared
with the target's truth position (truth.csv target_n, target_e) of the newest truth record at or before the
row's time, the frame's receipt on the GCS's wall clock: the record of the frame it was computed from, as
box_iou_mean matches boxes (server.evaluation.report).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.evaluation.records import Run


def ground_errors(run: Run) -> np.ndarray:
    """Horizontal error of each estimate, metres (n,); empty without estimates or truth."""
    tk, tr = run.streams.get("track") or {}, run.streams.get("truth") or {}
    if any(c not in tk for c in ("t", "gn", "ge")) or any(c not in tr for c in ("t", "target_n", "target_e")):
        return np.zeros(0)
    if not len(tr["t"]):
        return np.zeros(0)
    est = np.column_stack([np.asarray(tk["gn"], dtype=float), np.asarray(tk["ge"], dtype=float)])
    t_rows = np.asarray(tk["t"], dtype=float)
    order = np.argsort(tr["t"], kind="stable")
    tt = np.asarray(tr["t"], dtype=float)[order]
    truth = np.column_stack([np.asarray(tr[c], dtype=float)[order] for c in ("target_n", "target_e")])
    idx = np.searchsorted(tt, t_rows, side="right") - 1
    ok = (idx >= 0) & np.all(np.isfinite(est), axis=1)
    idx = np.where(idx >= 0, idx, 0)
    ok &= np.all(np.isfinite(truth[idx]), axis=1)
    return np.linalg.norm(est[ok] - truth[idx[ok]], axis=1)


def ground_error(run: Run) -> dict[str, Any]:
    """Summary fields: ground_error_mean_m, ground_error_p95_m (None without estimates), ground_samples."""
    err = ground_errors(run)
    if not len(err):
        return {"ground_error_mean_m": None, "ground_error_p95_m": None, "ground_samples": 0}
    return {
        "ground_error_mean_m": round(float(err.mean()), 4),
        "ground_error_p95_m": round(float(np.percentile(err, 95)), 4),
        "ground_samples": len(err),
    }
