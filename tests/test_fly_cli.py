"""`tar-gcs fly`: bad input exits 2 with one line; a real headless flight against tar-sim (slow)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.evaluation.records import load_run
from server.experiments.sim_process import SimProcess

# A tag waiting at the origin (the drone's home) for 30 s, then moving 1.2 m east in 4 s and waiting again.
SCENARIO = """
description: fly test - AprilTag still below home, then a short move east
ground: {texture: grass, tile_m: 4.0, extent_m: 60.0}
target:
  kind: apriltag
  tag_id: 0
  size_m: 0.6
  motion: {kind: stop_and_go, center: [0.0, -1.2], heading_deg: 90.0, speed_m_s: 0.3, length_m: 10.0,
           go_s: 4.0, stop_s: 30.0, phase_s: 4.0}
camera: {width: 640, height: 480, hfov_deg: 70.0, tilt_deg: -90.0, grayscale: false, noise_std: 2.0}
"""
ALT_M = 4.0


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--box", "1,2,3"], "--box needs 4"),
        (["--box", "50,50,40,60"], "empty"),
        (["--click", "x,1"], "--click needs 2"),
        (["--template", "missing.png"], "cannot read --template"),
        (["--box", "1,1,50,50", "--duration", "0"], "--duration"),
        (["--box", "1,1,50,50", "--truth", "tcp://x"], "udp://HOST:PORT"),
        (["--box", "1,1,50,50", "--takeoff-alt", "500"], "takeoff_alt_m"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    extra: list[str], match: str, capsys: pytest.CaptureFixture
) -> None:
    assert main(["fly", "rtsp://127.0.0.1:1/live", "--mavlink", "udpin://0.0.0.0:14999", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tar-gcs fly: error: ")
    assert match in err
    assert err.count("\n") == 1


def test_bad_mavlink_url_is_bad_input(capsys: pytest.CaptureFixture) -> None:
    assert main(["fly", "rtsp://127.0.0.1:1/live", "--mavlink", "14540", "--click", "5,5"]) == 2
    assert "not a MAVSDK URL" in capsys.readouterr().err


def _box_below(alt_m: float, size_m: float = 0.6, pad_px: float = 8.0) -> str:
    f = 320.0 / math.tan(math.radians(35.0))
    half = 0.5 * f * size_m / (alt_m + 0.1) + pad_px
    return f"{320 - half:.0f},{240 - half:.0f},{320 + half:.0f},{240 + half:.0f}"


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_fly_against_the_simulator_takes_off_follows_and_lands(tmp_path: Path) -> None:
    scenario = tmp_path / "fly_test.yaml"
    scenario.write_text(SCENARIO)
    record = tmp_path / "runs"
    with SimProcess(str(scenario), log_path=tmp_path / "sim.log") as sim:
        ep = sim.start()
        cmd = [sys.executable, "-m", "server.cli", "fly", ep.video_url, "--mavlink", ep.mavlink_url,
               "--box", _box_below(ALT_M), "--takeoff-alt", str(ALT_M), "--duration", "20",
               "--record", str(record), "--truth", ep.truth_url]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=360)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    for step in ("airborne", "engaged", "STOP: Hold", "landed and disarmed"):
        assert step in proc.stdout
    (folder,) = record.iterdir()
    run = load_run(folder)
    assert run.summary is not None
    tr = run.streams["truth"]
    assert len(tr["drone_d"]) > 0, "no truth recorded: " + proc.stdout[-2000:] + proc.stderr[-2000:]
    assert np.nanmin(tr["drone_d"]) < -(ALT_M - 1.0)  # flew at altitude while engaged
    gap = np.hypot(tr["drone_n"] - tr["target_n"], tr["drone_e"] - tr["target_e"])
    assert gap[-30:].mean() < 0.8  # still over the target when STOP came
    moved = np.nanmax(tr["target_e"]) - np.nanmin(tr["target_e"])
    if moved > 0.5:  # the target's move fell inside the follow: the drone went with it
        assert np.nanmax(tr["drone_e"]) - np.nanmin(tr["drone_e"]) > 0.5 * moved
