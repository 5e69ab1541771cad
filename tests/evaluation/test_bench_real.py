"""benchmarks/bench_real.py on real footage: one short sequence with plain CSRT, as a real process.

The footage comes from Debian's opencv-doc: the fixture installs it with scripts/bench-data.sh (as CI
must), and fails with the script's message when that is impossible.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.evaluation.longterm import SequenceRecord, success_auc

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks" / "bench_real.py"
SEQUENCE, FRAMES = "vtest_jacket", 40  # a person walking across a static view: a box held still loses him


@pytest.fixture(scope="module")
def bench_data() -> None:
    done = subprocess.run(
        ["bash", str(ROOT / "scripts" / "bench-data.sh")],
        cwd=ROOT,
        env={**os.environ, "PYTHON": sys.executable},
        capture_output=True,
        text=True,
        timeout=900,
    )
    if done.returncode != 0:
        pytest.fail(f"scripts/bench-data.sh could not install the benchmark's footage: {done.stderr.strip()}")


def truth_frames() -> list:
    data = json.loads((ROOT / "benchmarks" / "data" / "real_truth.json").read_text())
    return next(s for s in data["sequences"] if s["name"] == SEQUENCE)["truth"][:FRAMES]


@pytest.mark.slow
def test_csrt_on_one_sequence_beats_a_box_held_still(bench_data, tmp_path):
    out = tmp_path / "bench.json"
    args = ["--trackers", "csrt", "--sequences", SEQUENCE, "--max-frames", str(FRAMES), "--no-pairs"]
    done = subprocess.run(
        [sys.executable, str(BENCH), *args, "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert f"| {SEQUENCE} | dev | {FRAMES - 1} | csrt |" in done.stdout
    result = json.loads(out.read_text())
    csrt = result["overall"]["dev"]["csrt"]
    truth = truth_frames()
    # what a tracker that never moves from the init box scores on the same scored frames (1..n-1)
    still = SequenceRecord.from_frames(truth[1:], [truth[0]] * (FRAMES - 1), [None] * (FRAMES - 1), 10.0)
    assert csrt["auc"] > success_auc(still) + 0.2  # the person leaves his first box within ~2 s
    assert 0.0 <= csrt["precision_20"] <= 1.0
    assert 0.0 < csrt["f"] <= 1.0
    assert csrt["redetect_s"] == []  # no absence in these frames
    boxes = result["results"]["csrt"]["sequences"][SEQUENCE]["boxes"]
    assert len(boxes) == FRAMES
    assert np.allclose(boxes[0], truth[0])  # frame 0 is the init box


@pytest.mark.slow
def test_missing_footage_is_one_clear_line(tmp_path):
    done = subprocess.run(
        [sys.executable, str(BENCH), "--trackers", "csrt", "--no-pairs"],
        cwd=ROOT,
        env={"PATH": "/usr/bin:/bin", "TAR_GCS_BENCH_DATA": str(tmp_path), "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "make bench-data" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
