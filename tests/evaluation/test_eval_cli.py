"""`tar-gcs eval`: bad input, the suite's cases and queries, and real runs against tar-sim (slow)."""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.experiments.runner import EvalError
from server.experiments.suite import (
    PAPER_MEAN_DTW_M,
    Case,
    median_run,
    paper_suite,
    read_template,
    results_table,
    truth_query,
)
from server.pipeline.types import Box, Click
from sim.scenario import load_scenario
from sim.template import template_image, write_template

SUMMARY_KEYS = ("mean_dtw_m", "dtw_distance_m", "tracked_fraction", "redetections", "unrecovered_losses",
                "reacquire_s", "box_iou_mean")  # fmt: skip


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--scenario", "no_such_scenario"], "cannot read scenario"),
        (["--scenario", "apriltag_sine", "--duration", "0"], "--duration"),
        (["--scenario", "apriltag_sine", "--config", "missing.yaml"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], match: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tar-gcs eval: error: ")
    assert match in err
    assert err.count("\n") == 1


def test_a_bad_settings_value_is_bad_input_before_the_simulator_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("flight:\n  keep_in_view: maybe\n")
    out = tmp_path / "out"
    assert main(["eval", "--scenario", "apriltag_sine", "--config", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tar-gcs eval: error: invalid settings")
    assert "flight.keep_in_view" in err
    assert err.count("\n") == 1
    assert not out.exists()  # nothing started, nothing written


def test_the_paper_suite_covers_its_cases_and_names() -> None:
    names = [c.name for c in paper_suite()]
    assert len(names) == len(set(names))
    for paper_case in PAPER_MEAN_DTW_M:
        if "_fan_" in paper_case:
            assert paper_case in names
    assert {"apriltag_fan_click_no", "turtle_fan_click_no"} <= set(names)
    assert any(c.perception == "oracle" for c in paper_suite())
    for c in paper_suite():
        assert load_scenario(c.scenario).target.kind == ("apriltag" if c.target == "apriltag" else "photo")
        assert bool(load_scenario(c.scenario).occluders) == c.obstruction


@pytest.mark.parametrize("scenario", ["apriltag_sine", "turtle_sine", "circle"])
def test_template_is_the_rotated_texture_in_the_cameras_colours(scenario: str, tmp_path: Path) -> None:
    sc = load_scenario(scenario)
    img = template_image(sc)
    assert img.dtype == np.uint8
    assert img.ndim == 3
    assert img.shape[2] == 3
    assert img.shape[0] == img.shape[1] > 160  # rotated 20 deg: the square grows past the 160 px texture
    same = np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 1], img[..., 2])
    assert same or not sc.camera.grayscale  # a grey camera gets a grey template
    assert img[0, 0].tolist() == [128, 128, 128]  # the rotation's corner fill, not a frame's pixels
    write_template(sc, tmp_path / "t.png")  # what `tar-sim --template` writes and the eval reads
    assert np.array_equal(read_template(tmp_path / "t.png").image, img)


def test_a_missing_template_picture_is_an_eval_error(tmp_path: Path) -> None:
    (tmp_path / "t.png").write_bytes(b"not a png")
    with pytest.raises(EvalError, match="no readable template"):
        read_template(tmp_path / "t.png")


def test_truth_query_waits_for_the_target_near_the_centre() -> None:
    rec = {"visible": True, "target_box": [300.0, 220.0, 340.0, 260.0]}
    assert truth_query(rec, "box", (640, 480)) == Box(300.0, 220.0, 340.0, 260.0)
    assert truth_query(rec, "click", (640, 480)) == Click(320.0, 240.0)
    assert truth_query({**rec, "visible": False}, "box", (640, 480)) is None
    assert truth_query({**rec, "target_box": [10.0, 10.0, 50.0, 50.0]}, "box", (640, 480)) is None
    assert truth_query(None, "box", (640, 480)) is None


def test_results_table_puts_paper_numbers_beside_ours() -> None:
    s = {"mean_dtw_m": 0.25, "tracked_fraction": 0.9, "redetections": 1, "unrecovered_losses": 0,
         "reacquire_s": [1.5], "box_iou_mean": 0.7}  # fmt: skip
    table = results_table([(Case("apriltag", "template", False), s, None),
                           (Case("turtle", "template", True), None, "tracking never acquired")])  # fmt: skip
    lines = table.splitlines()
    assert lines[0].startswith("| case |")
    assert set(lines[1]) == {"|", "-"}
    row = next(ln for ln in lines if ln.startswith("| apriltag_fan_dino_no "))
    assert "| 0.250 | 0.67 | 0.3 | yes |" in row
    failed = next(ln for ln in lines if ln.startswith("| turtle_fan_dino_o "))
    assert "failed: tracking never acquired" in failed
    assert "1.65" in failed


def test_a_repeated_case_reports_its_median_run_and_every_run() -> None:
    def run(dtw: float, unrecovered: int = 0) -> dict:
        return {"mean_dtw_m": dtw, "tracked_fraction": 0.9, "redetections": 2,
                "unrecovered_losses": unrecovered, "reacquire_s": [3.1], "box_iou_mean": 0.4}  # fmt: skip

    s, err = median_run([(run(0.9, 1), None), (run(0.4), None), (run(0.2), None)])
    assert err is None
    assert s["mean_dtw_m"] == 0.4  # the middle run, its own columns with it
    assert s["unrecovered_losses"] == 0
    assert s["runs_mean_dtw_m"] == [0.9, 0.4, 0.2]  # in run order
    s, _ = median_run(
        [(run(0.3), None), (None, "tar-sim hung")]
    )  # even: the worse middle; a failure is worst
    assert s is None
    s, _ = median_run([(run(0.3), None), (None, "tar-sim hung"), (run(0.35), None)])
    assert s["mean_dtw_m"] == 0.35
    assert s["runs_mean_dtw_m"] == [0.3, None, 0.35]
    row = results_table([(Case("turtle", "template", True), s, None)]).splitlines()[2]
    assert "| 0.350 (0.30, failed, 0.35) | 1.65 | 0.5 | yes |" in row
    with pytest.raises(ValueError, match="at least one"):
        median_run([])


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--suite", "paper", "--repeat", "0"], "--repeat 0"),
        (["--scenario", "apriltag_sine", "--repeat", "3"], "for --suite"),
    ],
)
def test_repeat_is_checked(args: list[str], match: str, capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", *args]) == 2
    assert match in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- real runs
def _eval(tmp: Path, *args: str, timeout_s: float = 360.0) -> tuple[subprocess.CompletedProcess[str], dict]:
    out = tmp / "out"
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "eval",
        "--scenario",
        "apriltag_sine",
        "--out",
        str(out),
        *args,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return proc, summary


def _rtsp_port_closed(stdout: str) -> bool:
    m = re.search(r"tar-sim up: rtsp://127\.0\.0\.1:(\d+)/", stdout)
    assert m, stdout[-2000:]
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", int(m.group(1)))) != 0


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_eval_oracle_follows_and_leaves_nothing_behind(tmp_path: Path) -> None:
    proc, s = _eval(tmp_path, "--perception", "oracle", "--duration", "20")
    assert proc.returncode == 0, proc.stderr[-2000:]
    for key in SUMMARY_KEYS:
        assert key in s
    assert s["perception"] == "oracle"
    assert math.isfinite(s["mean_dtw_m"])
    assert s["mean_dtw_m"] < 1.0  # the controller alone keeps over a 0.4 m/s target
    assert s["duration_s"] > 15.0
    assert (tmp_path / "out" / "trajectory.png").stat().st_size > 5000
    assert (tmp_path / "out" / "dtw.png").stat().st_size > 5000
    assert list((tmp_path / "out" / "runs").glob("*/truth.csv"))
    # tar-sim's own truth from its first frame: the approach too, which the run record (from engage) lacks
    sim_truth = [json.loads(line) for line in (tmp_path / "out" / "sim_truth.jsonl").read_text().splitlines()]
    run_truth = next((tmp_path / "out" / "runs").glob("*/truth.csv")).read_text().splitlines()
    assert len(sim_truth) > len(run_truth) - 1 > 0
    assert sim_truth[0]["frame"] < int(run_truth[1].split(",")[1])
    assert "landed and disarmed" in proc.stdout
    assert _rtsp_port_closed(proc.stdout)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_eval_pipeline_box_tracks_and_follows(tmp_path: Path) -> None:
    proc, s = _eval(tmp_path, "--modality", "box", "--duration", "20")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert s["perception"] == "pipeline"
    assert s["frames"] > 20
    assert s["tracked_fraction"] > 0.5
    assert s["box_iou_mean"] is not None
    assert s["box_iou_mean"] > 0.1  # the tracked box is on the target, not on the grass
    assert s["mean_dtw_m"] < 1.5  # it follows (the goal, 0.3 m, is reported in docs/results.md)
    assert _rtsp_port_closed(proc.stdout)
