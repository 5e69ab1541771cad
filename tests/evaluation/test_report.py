"""The run report on synthetic run folders: known trajectories -> known DTW, IoU matched by time, losses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from server.evaluation.dtw import dtw
from server.evaluation.records import RunRecorder, load_run
from server.evaluation.report import (
    ReportError,
    box_iou,
    mean_box_iou,
    summarize_run,
    track_events,
    write_report,
)

T0 = 1_700_000_000.0


def make_run(
    folder: Path,
    *,
    n: int = 100,
    rate_hz: float = 10.0,
    offset_e_m: float = 0.5,
    states: list[str] | None = None,
    box_shift_px: float = 0.0,
    lag_s: float = 0.0,
    visible: list[int] | None = None,
) -> Path:
    """A run folder: target on a straight line north at 1 m/s, drone offset_e_m east of it and lag_s behind.

    Truth boxes are 40x40 px at x = 100 + i; the tracker reports the same box shifted right by box_shift_px,
    at the truth's time plus 20 ms (received after rendering).
    """
    rec = RunRecorder(folder, {"scenario": "synthetic"})
    for i in range(n):
        t = T0 + i / rate_hz
        north = i / rate_hz
        box_t = {"box_x0": 100.0 + i, "box_y0": 50.0, "box_x1": 140.0 + i, "box_y1": 90.0}
        rec.record("truth", {"t": t, "frame": i, "drone_n": north - lag_s, "drone_e": offset_e_m,
                             "drone_d": -5.0, "target_n": north, "target_e": 0.0, "target_d": 0.0,
                             "visible": visible[i] if visible else 1, **box_t})  # fmt: skip
        state = states[i] if states else "tracking"
        box = (100.0 + i + box_shift_px, 50.0, 140.0 + i + box_shift_px, 90.0)
        rec.record("track", {"t": t + 0.02, "frame": i, "state": state, "score": 0.9,
                             **dict(zip(("x0", "y0", "x1", "y1"), box, strict=True))})  # fmt: skip
    rec.close({"reason": "operator STOP"})
    return folder


def test_known_trajectories_give_known_dtw(tmp_path: Path) -> None:
    s = summarize_run(make_run(tmp_path / "r", offset_e_m=0.5))
    assert s["mean_dtw_m"] == pytest.approx(0.5, abs=1e-3)
    # 10 Hz over 9.9 s: 100 common samples, a diagonal path of 100 steps of 0.5 m.
    assert s["dtw_distance_m"] == pytest.approx(0.5 * 100, rel=0.02)
    assert s["tracked_fraction"] == 1.0
    assert s["stop_reason"] == "operator STOP"


def test_a_lagging_drone_scores_the_dtw_of_the_recorded_truth(tmp_path: Path) -> None:
    folder = make_run(tmp_path / "r", offset_e_m=0.0, lag_s=1.0)
    s = summarize_run(folder)
    tr = load_run(folder).streams["truth"]
    ref = dtw(
        np.column_stack([tr["drone_n"], tr["drone_e"]]), np.column_stack([tr["target_n"], tr["target_e"]])
    )
    assert s["mean_dtw_m"] == pytest.approx(ref.mean_distance, abs=1e-4)
    # DTW forgives the lag along the path: far below the 1 m point-by-point gap, but not zero.
    assert 0.0 < s["mean_dtw_m"] < 0.2


def test_box_iou_rows() -> None:
    a = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], float)
    assert box_iou(a, b) == pytest.approx([1.0, 50 / 150, 0.0])


@pytest.mark.parametrize(("shift", "expected"), [(0.0, 1.0), (10.0, 30 * 40 / (2 * 1600 - 30 * 40))])
def test_box_iou_matched_by_time(tmp_path: Path, shift: float, expected: float) -> None:
    folder = make_run(tmp_path / "r", box_shift_px=shift)
    assert mean_box_iou(load_run(folder)) == pytest.approx(expected, abs=1e-6)


def test_box_iou_ignores_frames_not_tracking_and_returns_none_without_any(tmp_path: Path) -> None:
    folder = make_run(tmp_path / "r", states=["acquiring"] * 100)
    assert mean_box_iou(load_run(folder)) is None
    assert summarize_run(folder)["box_iou_mean"] is None


def test_losses_reacquisitions_and_unrecovered() -> None:
    states = ["tracking"] * 3 + ["lost"] * 2 + ["redetecting"] + ["tracking"] * 2 + ["lost"] * 2
    t = np.arange(len(states)) * 0.5
    ev = track_events(states, t)
    assert ev["losses"] == 2
    assert ev["redetections"] == 1
    assert ev["reacquire_s"] == [1.5]
    assert ev["unrecovered_losses"] == 1


def test_tracked_fraction_and_summary_counts(tmp_path: Path) -> None:
    states = ["tracking"] * 40 + ["lost"] * 10 + ["tracking"] * 50
    s = summarize_run(make_run(tmp_path / "r", states=states))
    assert s["tracked_fraction"] == pytest.approx(0.9)
    assert (s["redetections"], s["unrecovered_losses"]) == (1, 0)
    assert s["reacquire_s"] == [pytest.approx(1.0, abs=1e-3)]


@pytest.mark.parametrize(
    ("hidden_until", "unrecovered", "censored"),
    # 10 Hz: the loss at frame 60, the target hidden from there until `hidden_until`, the run ends at 99
    [(100, 0, 1), (85, 0, 1), (75, 1, 0), (60, 1, 0)],
)
def test_a_loss_open_at_the_end_is_censored_unless_the_target_was_visible_2_s(
    tmp_path: Path, hidden_until: int, unrecovered: int, censored: int
) -> None:
    states = ["tracking"] * 60 + ["redetecting"] * 40
    visible = [1] * 60 + [0] * (hidden_until - 60) + [1] * (100 - hidden_until)
    s = summarize_run(make_run(tmp_path / "r", states=states, visible=visible))
    assert (s["unrecovered_losses"], s["censored_losses"]) == (unrecovered, censored)


def test_write_report_writes_summary_and_figures(tmp_path: Path) -> None:
    folder = make_run(tmp_path / "r")
    out = tmp_path / "out"
    s = write_report(folder, out, extra={"case": "synthetic_case"})
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == s
    assert on_disk["case"] == "synthetic_case"
    for key in ("mean_dtw_m", "dtw_distance_m", "tracked_fraction", "redetections", "unrecovered_losses",
                "reacquire_s", "box_iou_mean"):  # fmt: skip
        assert key in on_disk
    for name in ("trajectory.png", "dtw.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 5000


def test_a_run_without_truth_is_a_clear_error(tmp_path: Path) -> None:
    rec = RunRecorder(tmp_path / "r", {})
    rec.record("track", {"t": T0, "frame": 0, "state": "tracking"})
    rec.close()
    with pytest.raises(ReportError, match="truth"):
        summarize_run(tmp_path / "r")


def test_oracle_tracked_fraction_is_the_visible_share(tmp_path: Path) -> None:
    folder = make_run(tmp_path / "r", states=["idle"] * 100)
    s = summarize_run(folder, oracle=True)
    assert s["tracked_fraction"] == 1.0
    assert s["box_iou_mean"] is None
    assert math.isfinite(s["mean_dtw_m"])
