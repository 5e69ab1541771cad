"""Bounded run buffers: TrajectoryBuffer decimates instead of growing; the live DTW scores a recent window
and the whole run is scored when it ends (RunTracker)."""

from __future__ import annotations

import numpy as np
import pytest

from server.evaluation.records import RunRecorder, load_run
from server.evaluation.score import follow_dtw
from server.mission_state import LIVE_WINDOW_S, RunTracker
from server.trajectory_buffer import TrajectoryBuffer


def row(t: float, lag_m: float = 1.0) -> tuple[float, ...]:
    return (t, 0.0, t, -5.0, 0.0, t + lag_m, 0.0)


def test_samples_closer_than_min_dt_are_skipped():
    b = TrajectoryBuffer(min_dt_s=0.05, max_rows=100)
    kept = [b.append(row(i / 30.0)) for i in range(30)]  # 30 Hz for 1 s
    assert sum(kept) == 15  # every second one: 20 Hz at most, here 15 Hz
    assert not b.append(row(0.5))  # earlier than the newest
    assert np.all(np.diff(b.all()[:, 0]) >= 0.05 - 1e-9)


def test_a_full_buffer_halves_its_rate_and_never_grows():
    b = TrajectoryBuffer(min_dt_s=0.05, max_rows=64)
    for i in range(10_000):
        b.append(row(i * 0.05))
    assert len(b) <= 64
    t = b.all()[:, 0]
    assert t[0] == 0.0  # the start of the run is still there
    assert t[-1] > 10_000 * 0.05 - 100 * b.min_dt_s  # ... and its recent end
    assert b.min_dt_s > 0.05


def test_recent_is_the_last_window():
    b = TrajectoryBuffer()
    for i in range(1000):
        b.append(row(i * 0.1))
    r = b.recent(10.0)
    assert r[0, 0] == pytest.approx(99.9 - 10.0)
    assert r[-1, 0] == pytest.approx(99.9)


def _tracker_with_run(tmp_path, seconds: float, hz: float = 30.0) -> RunTracker:
    """A run whose drone flies 3 m beside the target's path for the first half, 0.5 m for the second."""
    tr = RunTracker()
    tr.open(RunRecorder(tmp_path / "run-x", {"test": True}))
    for i in range(int(seconds * hz)):
        t = 1000.0 + i / hz
        side = 3.0 if i < seconds * hz / 2 else 0.5
        target = {"n": 0.0, "e": t, "d": 0.0}
        tr.record_truth({"stamp": t, "drone": {"n": side, "e": t, "d": -5.0}, "target": target})
    return tr


def _dtw(*args):
    return follow_dtw(*args, backend="numpy")


def test_live_dtw_scores_the_recent_window_and_the_summary_the_whole_run(tmp_path):
    tr = _tracker_with_run(tmp_path, seconds=2 * LIVE_WINDOW_S + 60.0)
    live = tr.live_dtw(_dtw)
    assert live["window_s"] == LIVE_WINDOW_S
    assert live["mean_m"] == pytest.approx(0.5, abs=0.05)  # the window lies in the good half
    finish = tr.detach("test")
    assert tr.recorder is None
    assert tr.finishing == "run-x"
    assert tr.detach("again") is None  # one close per run
    summary = finish(_dtw)
    assert tr.finishing is None
    assert summary["mean_dtw_m"] == pytest.approx(1.75, abs=0.1)  # the whole run: half at 3 m, half at 0.5
    assert load_run(tmp_path / "run-x").summary["mean_dtw_m"] == pytest.approx(summary["mean_dtw_m"])
