"""Run records: written incrementally, read back, an interrupted run keeps what was flushed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from server.evaluation.records import RunRecorder, import_mocap_csv, list_runs, load_run, new_run_id


def fill(rec: RunRecorder, n: int) -> None:
    for i in range(n):
        rec.record("telemetry", {"t": i * 0.1, "n": i, "e": -i, "d": -5.0, "flight_mode": "OFFBOARD"})
        rec.record("track", {"t": i * 0.1, "frame": i, "state": "tracking", "score": 0.9, "x0": 1.0})


def test_round_trip(tmp_path):
    rec = RunRecorder(tmp_path / "r1", {"scenario": "apriltag_sine"})
    fill(rec, 20)
    rec.event("loss", frame=7)
    rec.close({"mean_dtw_m": 0.2, "duration_s": 2.0})
    run = load_run(tmp_path / "r1")
    assert run.complete
    assert run.meta["scenario"] == "apriltag_sine"
    np.testing.assert_allclose(run.streams["telemetry"]["n"], np.arange(20))
    assert run.streams["telemetry"]["flight_mode"][0] == "OFFBOARD"
    assert np.isnan(run.streams["track"]["x1"]).all()  # never given -> blank -> NaN
    assert run.events[0]["kind"] == "loss"
    assert run.events[0]["frame"] == 7


def test_refuses_to_overwrite_a_run(tmp_path):
    RunRecorder(tmp_path / "r1", {}).close()
    with pytest.raises(FileExistsError):
        RunRecorder(tmp_path / "r1", {})


def test_truncated_last_line_is_dropped(tmp_path):
    rec = RunRecorder(tmp_path / "r", {})
    fill(rec, 5)
    rec.close()
    p = tmp_path / "r" / "telemetry.csv"
    p.write_text(p.read_text() + "0.6,99,")  # a crash mid-line
    (tmp_path / "r" / "events.jsonl").write_text('{"t": 1, "kind": "stop"}\n{"t": 2, "ki')
    run = load_run(tmp_path / "r")
    assert len(run.streams["telemetry"]["t"]) == 5
    assert [e["kind"] for e in run.events] == ["stop"]
    assert not run.complete


CHILD = """
import sys, time
from server.evaluation.records import RunRecorder
rec = RunRecorder(sys.argv[1], {"scenario": "crash"}, flush_s=0.2)
i = 0
while True:
    rec.record("telemetry", {"t": time.time(), "n": i})
    i += 1
    if i == 50:
        print("ready", flush=True)
    time.sleep(0.01)
"""


def test_killed_process_loses_at_most_the_last_second(tmp_path):
    folder = tmp_path / "crash"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)
    killed_at = time.time()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5)
    run = load_run(folder)
    t = run.streams["telemetry"]["t"]
    assert len(t) >= 50
    assert killed_at - t[-1] <= 1.0
    assert not run.complete


def test_list_runs_newest_first(tmp_path):
    for name in ("run-a", "run-b"):
        RunRecorder(tmp_path / name, {"scenario": name}).close({"mean_dtw_m": 0.5, "duration_s": 1})
        time.sleep(0.01)
    (tmp_path / "junk").mkdir()
    runs = list_runs(tmp_path)
    assert [r["id"] for r in runs] == ["run-b", "run-a"]
    assert runs[0]["mean_dtw_m"] == 0.5


def test_new_run_id_is_safe():
    rid = new_run_id()
    assert rid.startswith("run-")
    assert "/" not in rid


def test_mocap_import(tmp_path):
    src = tmp_path / "mocap.csv"
    src.write_text(
        "t,drone_n,drone_e,drone_d,target_n,target_e,target_d\n0,0,0,-5,1,1,0\n0.1,0.1,0,-5,1.1,1,0\n"
    )
    RunRecorder(tmp_path / "real", {}).close()
    assert import_mocap_csv(src, tmp_path / "real") == 2
    run = load_run(tmp_path / "real")
    np.testing.assert_allclose(run.streams["truth"]["target_n"], [1.0, 1.1])


def test_mocap_import_names_missing_columns(tmp_path):
    src = tmp_path / "bad.csv"
    src.write_text("t,x\n0,1\n")
    with pytest.raises(ValueError, match="target_n"):
        import_mocap_csv(src, tmp_path)


def test_meta_is_json(tmp_path):
    RunRecorder(tmp_path / "m", {"settings": {"a": 1}}).close()
    meta = json.loads(Path(tmp_path / "m" / "meta.json").read_text())
    assert meta["settings"] == {"a": 1}
    assert meta["id"] == "m"
