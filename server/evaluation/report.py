"""The score of one recorded run, computed from its folder (server.evaluation.records), and its two figures.

`summarize_run(folder)` reads truth.csv, track.csv and events.jsonl and returns the evaluation summary:
    mean_dtw_m, dtw_distance_m: DTW between the drone's and the target's horizontal (N-E) trajectories from
        the truth stream, resampled on one 10 Hz clock (the paper's mean DTW and distance, metres).
    tracked_fraction: frames in state tracking / frames processed while engaged (track.csv rows). With
        `oracle=True` (the servo ran on the truth box) it is the share of truth records with a visible target.
    redetections: track-state changes lost/redetecting -> tracking.
    unrecovered_losses: losses (tracking -> lost/redetecting) with no re-acquisition before the run ended,
        although the truth showed the target visible for at least CENSOR_VISIBLE_S after the loss.
    censored_losses: losses still open at the end that had less visible time than that (the run ended
        while the target was hidden, or just after it came back): not a failure to re-detect, counted apart.
    reacquire_s: seconds from each loss to its re-acquisition (list).
    occlusions: times the truth says the target went from visible to hidden while engaged.
    box_iou_mean: mean IoU of the tracked box (state tracking) against the truth box of the newest truth
        record rendered at or before the frame was received (both on the GCS's wall clock), over frames
        where the truth box exists and the target is visible; None when there are no such frames.
    identity_switch_frames: tracked frames whose box overlaps a distractor's truth box (truth.csv
        `distractors`, matched to the frame like box_iou_mean) better (IoU) than the target's;
        identity_switches: the episodes of such frames (runs of consecutive tracked frames).
    ground_error_mean_m, ground_error_p95_m, ground_samples: the GCS's estimate of the target's ground
        position against the truth's (server.evaluation.ground), metres; None without estimates.
    false_adoptions: acquisitions and re-acquisitions (each tracked frame that follows a frame in another
        state: acquiring, lost, redetecting) whose box does not overlap the target's truth box at all, or
        overlaps a distractor better: the tracker took something else for the target.
`write_figures(folder, out_dir)` draws trajectory.png (both trajectories, east right, north up, metres) and
dtw.png (the two resampled trajectories with the DTW alignment lines between them).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from server.evaluation.dtw import DTWResult, dtw
from server.evaluation.ground import ground_error
from server.evaluation.longterm import box_iou
from server.evaluation.records import Run, load_run, parse_distractor_cell
from server.evaluation.resample import TrajectoryInputError, align_trajectories

LOST_STATES = ("lost", "redetecting")


class ReportError(ValueError):
    """A run folder cannot be scored (missing or too short truth). The message is one clear line."""


def trajectories(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, drone, target) from the run's truth stream: (n,) s and (n, 3) NED m, finite rows only.

    Raises:
        ReportError: no truth stream or fewer than 2 complete rows.
    """
    tr = run.streams.get("truth") or {}
    cols = ("t", "drone_n", "drone_e", "drone_d", "target_n", "target_e", "target_d")
    if any(c not in tr for c in cols):
        raise ReportError(f"run {run.id} has no truth stream (truth.csv with {', '.join(cols)})")
    arr = np.column_stack([np.asarray(tr[c], dtype=np.float64) for c in cols])
    arr = arr[np.all(np.isfinite(arr), axis=1)]
    if len(arr) < 2:
        raise ReportError(f"run {run.id} has {len(arr)} complete truth rows; DTW needs at least 2")
    return arr[:, 0], arr[:, 1:4], arr[:, 4:7]


CENSOR_VISIBLE_S = 2.0  # visible time a loss needs before the end to count as unrecovered


def follow_alignment(run: Run, rate_hz: float = 10.0) -> tuple[np.ndarray, np.ndarray, DTWResult]:
    """The drone's and the target's N-E trajectories on one clock, (k, 2) m each, and their DTW."""
    t, drone, target = trajectories(run)
    try:
        _, a, b = align_trajectories(t, drone, t, target, rate_hz=rate_hz, plane="xy")
    except TrajectoryInputError as exc:
        raise ReportError(f"run {run.id}: {exc}") from None
    if len(a) < 2:
        raise ReportError(f"run {run.id} is shorter than one {1.0 / rate_hz:.2f} s sample")
    return a, b, dtw(a, b)


def truth_visibility(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(t, visible): the truth stream's times (GCS clock, s) in order and whether the target was visible
    (bool); both empty without a truth stream that has `visible`."""
    tr = run.streams.get("truth") or {}
    if "visible" not in tr or not len(tr["visible"]):
        return np.zeros(0), np.zeros(0, bool)
    order = np.argsort(tr["t"], kind="stable")
    return np.asarray(tr["t"], np.float64)[order], np.asarray(tr["visible"])[order] > 0.5


def visible_time_s(run: Run, since: float, until: float) -> float:
    """Seconds in [since, until] (GCS clock) during which the truth shows the target visible."""
    t, vis = truth_visibility(run)
    if not len(t):
        return 0.0
    dt = np.diff(t, append=t[-1])
    inside = (t >= since) & (t < until)
    return float(np.sum(dt[inside & vis]))


def track_events(states: list[str], t: np.ndarray) -> dict[str, Any]:
    """Losses and re-acquisitions from a per-frame state sequence (track.csv `state`, `t` in s).

    `open_since` is the time of a loss still open at the last frame (None when the run ended tracking).
    """
    reacquire: list[float] = []
    lost_since: float | None = None
    losses = 0
    prev = None
    for s, ti in zip(states, t, strict=True):
        if s in LOST_STATES and prev == "tracking":
            losses += 1
            lost_since = float(ti)
        elif s == "tracking" and prev in LOST_STATES and lost_since is not None:
            reacquire.append(round(float(ti) - lost_since, 3))
            lost_since = None
        prev = s
    return {"losses": losses, "redetections": len(reacquire), "reacquire_s": reacquire,
            "unrecovered_losses": int(lost_since is not None), "open_since": lost_since}  # fmt: skip


def mean_box_iou(run: Run) -> float | None:
    """Mean IoU of tracked boxes vs the truth box rendered at or before each frame's receipt (see module)."""
    tk, tr = run.streams.get("track") or {}, run.streams.get("truth") or {}
    need_tk, need_tr = ("t", "x0", "y0", "x1", "y1", "state"), ("t", "visible", "box_x0", "box_y0")
    if any(c not in tk for c in need_tk) or any(c not in tr for c in need_tr) or not len(tr["t"]):
        return None
    tracking = np.array([s == "tracking" for s in tk["state"]], dtype=bool)
    boxes = np.column_stack([tk[c] for c in ("x0", "y0", "x1", "y1")])[tracking]
    t_frames = np.asarray(tk["t"])[tracking]
    order = np.argsort(tr["t"], kind="stable")
    tt = np.asarray(tr["t"])[order]
    truth_boxes = np.column_stack([tr[c] for c in ("box_x0", "box_y0", "box_x1", "box_y1")])[order]
    visible = np.asarray(tr["visible"])[order] > 0.5
    idx = np.searchsorted(tt, t_frames, side="right") - 1
    ok = idx >= 0
    idx = np.where(ok, idx, 0)
    ok &= visible[idx] & np.all(np.isfinite(truth_boxes[idx]), axis=1) & np.all(np.isfinite(boxes), axis=1)
    if not ok.any():
        return None
    return float(box_iou(boxes[ok], truth_boxes[idx[ok]]).mean())


def _frame_truth(run: Run) -> tuple[list[str], np.ndarray, np.ndarray, list[Any]] | None:
    """Per track row: (states, boxes (n, 4) px, the target's truth box (n, 4; NaN: none), the distractors
    cell) of the newest truth record at or before the row's time; None without both streams."""
    tk, tr = run.streams.get("track") or {}, run.streams.get("truth") or {}
    if any(c not in tk for c in ("t", "x0", "y0", "x1", "y1", "state")) or "box_x0" not in tr:
        return None
    if not len(tr.get("t", [])) or not len(tk["t"]):
        return None
    order = np.argsort(tr["t"], kind="stable")
    truth_boxes = np.column_stack(
        [np.asarray(tr[c], np.float64) for c in ("box_x0", "box_y0", "box_x1", "box_y1")]
    )
    cells = tr.get("distractors")
    cells = list(cells) if isinstance(cells, list) else [""] * len(tr["t"])
    idx = np.searchsorted(np.asarray(tr["t"])[order], np.asarray(tk["t"]), side="right") - 1
    boxes = np.column_stack([np.asarray(tk[c], np.float64) for c in ("x0", "y0", "x1", "y1")])
    target = np.where((idx >= 0)[:, None], truth_boxes[order][np.maximum(idx, 0)], np.nan)
    near = [cells[order[i]] if i >= 0 else "" for i in idx]
    return list(tk["state"]), boxes, target, near


def _wrong_identity(box: np.ndarray, target: np.ndarray, cell: Any) -> tuple[bool, bool]:
    """(a distractor overlaps box better than the target does, box misses the target entirely)."""
    if not np.all(np.isfinite(box)):
        return False, False
    t_iou = float(box_iou(box[None], target[None])[0]) if np.all(np.isfinite(target)) else 0.0
    others = parse_distractor_cell(cell)
    d_iou = max((float(box_iou(box[None], np.array([b]))[0]) for b in others.values()), default=0.0)
    return d_iou > t_iou, t_iou <= 0.0


def identity_scores(run: Run) -> dict[str, int]:
    """identity_switch_frames, identity_switches and false_adoptions of a run (see the module docstring)."""
    out = {"identity_switch_frames": 0, "identity_switches": 0, "false_adoptions": 0}
    rows = _frame_truth(run)
    if rows is None:
        return out
    states, boxes, target, cells = rows
    prev_state, prev_switch = None, False
    for state, box, tbox, cell in zip(states, boxes, target, cells, strict=True):
        switch = False
        if state == "tracking":
            switch, miss = _wrong_identity(box, tbox, cell)
            out["identity_switch_frames"] += switch
            out["identity_switches"] += switch and not prev_switch
            if prev_state != "tracking":  # an acquisition or a re-acquisition
                out["false_adoptions"] += switch or miss
        prev_state, prev_switch = state, switch
    return out


def occlusions(run: Run) -> int:
    """Visible -> hidden transitions of the target in the truth stream (in its time order)."""
    _, vis = truth_visibility(run)
    return int(np.count_nonzero(vis[:-1] & ~vis[1:]))


def summarize_run(folder: str | Path, *, oracle: bool = False, rate_hz: float = 10.0) -> dict[str, Any]:
    """The evaluation summary of a run folder (fields in the module docstring).

    Raises:
        ReportError: the folder has no usable truth stream. FileNotFoundError: no meta.json.
    """
    run = load_run(folder)
    _, _, res = follow_alignment(run, rate_hz)
    tk = run.streams.get("track") or {}
    states = list(tk.get("state", []))
    tk_t = np.asarray(tk.get("t", []), dtype=np.float64)
    ev = track_events(states, tk_t)
    censored = 0
    if ev["open_since"] is not None and visible_time_s(run, ev["open_since"], tk_t[-1]) < CENSOR_VISIBLE_S:
        censored, ev["unrecovered_losses"] = 1, 0
    truth_t = np.asarray((run.streams.get("truth") or {}).get("t", []))
    if oracle:
        vis = np.asarray(run.streams["truth"]["visible"])
        tracked = float(np.mean(vis > 0.5)) if len(vis) else None
    else:
        tracked = sum(s == "tracking" for s in states) / len(states) if states else None
    return {
        "run": run.id,
        "perception": "oracle" if oracle else "pipeline",
        "duration_s": round(float(truth_t.max() - truth_t.min()), 2) if len(truth_t) else None,
        "mean_dtw_m": round(res.mean_distance, 4),
        "dtw_distance_m": round(res.distance, 3),
        "tracked_fraction": None if tracked is None else round(tracked, 4),
        "frames": len(states),
        "redetections": ev["redetections"],
        "losses": ev["losses"],
        "unrecovered_losses": ev["unrecovered_losses"],
        "censored_losses": censored,
        "reacquire_s": ev["reacquire_s"],
        "occlusions": occlusions(run),
        "box_iou_mean": None if oracle else _round(mean_box_iou(run)),
        **(identity_scores(run) if not oracle else {}),
        **(ground_error(run) if not oracle else {}),
        "stop_reason": (run.summary or {}).get("reason"),
    }


def _round(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, nd)


def write_figures(folder: str | Path, out_dir: str | Path, *, title: str = "") -> list[Path]:
    """Draw trajectory.png and dtw.png of a run into out_dir (matplotlib, Agg backend). Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = load_run(folder)
    _, drone, target = trajectories(run)
    a, b, res = follow_alignment(run)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "trajectory.png", out / "dtw.png"]
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(target[:, 1], target[:, 0], "-", color="tab:orange", label="target (truth)")
    ax.plot(drone[:, 1], drone[:, 0], "-", color="tab:blue", label="drone (truth)")
    _finish(ax, f"{title or run.id}: trajectories", "east (m)", "north (m)")
    fig.savefig(paths[0], dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 6))
    step = max(1, len(res.path) // 150)
    for i, j in res.path[::step]:
        ax.plot([a[i, 1], b[j, 1]], [a[i, 0], b[j, 0]], "-", color="0.6", lw=0.6)
    ax.plot(b[:, 1], b[:, 0], ".-", color="tab:orange", ms=2, label="target")
    ax.plot(a[:, 1], a[:, 0], ".-", color="tab:blue", ms=2, label="drone")
    _finish(ax, f"DTW alignment: mean {res.mean_distance:.3f} m, distance {res.distance:.1f} m", "east (m)",
            "north (m)")  # fmt: skip
    fig.savefig(paths[1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return paths


def _finish(ax: Any, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def write_report(folder: str | Path, out_dir: str | Path, *, oracle: bool = False,
                 extra: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """summary.json (summarize_run + extra) and the two figures in out_dir; returns the summary."""
    summary = {**(extra or {}), **summarize_run(folder, oracle=oracle)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_figures(folder, out, title=str(summary.get("case") or ""))
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / "summary.json")
    return summary
