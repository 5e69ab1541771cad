"""`tar-gcs track` through the real process, on a short clip written from a real-photo scene."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import cv2
import pytest

from server.pipeline.track import iou
from server.pipeline.types import Box
from tests.pipeline import scenes

pytestmark = [pytest.mark.slow, pytest.mark.models]

TAR_GCS = Path(sys.executable).with_name("tar-gcs")
N = 60


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> tuple[Path, list[Box | None]]:
    frames = list(scenes.sequence(N, motion=scenes.ellipse_motion(rx=50, ry=25)))
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    scenes.write_clip(path, [image for image, _ in frames])
    return path, [truth for _, truth in frames]


def _run(*args: str, env: dict | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(TAR_GCS), "track", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def test_fast_run_writes_jsonl_and_video(clip, tmp_path: Path) -> None:
    path, truth = clip
    jsonl, out = tmp_path / "run.jsonl", tmp_path / "run.mp4"
    b = truth[0]
    box = f"{b.x0:g},{b.y0:g},{b.x1:g},{b.y1:g}"
    proc = _run(str(path), "--box", box, "--fast", "--jsonl", str(jsonl), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert f"frames {N}" in proc.stdout
    assert "re-detections" in proc.stdout
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert [r["frame"] for r in rows] == list(range(N))
    for r in rows:
        assert {"frame", "t", "state", "box", "score", "latency_ms", "redetections"} <= set(r)
        assert r["state"] in {"idle", "acquiring", "tracking", "lost", "redetecting"}
    tracked = [r for r in rows if r["state"] == "tracking"]
    assert len(tracked) >= N - 2  # --fast awaits the first acquisition
    good = [iou(Box(*r["box"]), truth[r["frame"]]) > 0.5 for r in tracked]
    assert sum(good) >= 0.9 * len(tracked)
    with av.open(str(out)) as container:
        decoded = list(container.decode(video=0))
    assert len(decoded) == N
    assert (decoded[0].width, decoded[0].height) == (640, 480)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.jsonl", "run.mp4"]


def test_paced_run_keeps_the_file_rate_and_drops_frames(clip, tmp_path: Path) -> None:
    path, truth = clip
    jsonl = tmp_path / "paced.jsonl"
    cx, cy = truth[0].center
    proc = _run(str(path), "--click", f"{cx:g},{cy:g}", "--jsonl", str(jsonl), "--redetect", "operator")
    assert proc.returncode == 0, proc.stderr
    frames = [json.loads(line)["frame"] for line in jsonl.read_text().splitlines()]
    assert frames == sorted(set(frames))
    assert frames[0] == 0
    assert frames[-1] >= N - 5  # paced: the clip is played to its end, not cut short
    first = proc.stdout.splitlines()[0]
    processed, dropped = int(first.split()[1]), int(first.split("pacing ")[1].split(")")[0])
    assert processed == len(frames)
    assert processed + dropped <= N


def _bad_cases(tmp: Path, clip: Path) -> list[tuple[list[str], dict, str]]:
    text = tmp / "not-a-video.mp4"
    text.write_text("hello")
    broken = tmp / "broken.png"
    broken.write_bytes(b"\x89PNG not really")
    return [
        ([str(clip), "--click", "9999,10"], {}, "outside"),
        ([str(clip), "--box", "10,10,10,60"], {}, "empty"),
        ([str(clip), "--click", "1,x"], {}, "--click"),
        ([str(clip), "--template", str(tmp / "missing.png")], {}, "template"),
        ([str(clip), "--template", str(broken)], {}, "template"),
        ([str(tmp / "missing.mp4"), "--click", "10,10"], {}, "missing.mp4"),
        ([str(text), "--click", "10,10"], {}, "not-a-video"),
        ([str(clip)], {}, "query"),
        ([str(clip), "--click", "10,10"], {"TAR_GCS_MODELS__DINO_PATH": str(tmp / "nope.onnx")}, "nope.onnx"),
    ]


def test_bad_input_exits_2_with_one_line_and_no_output(clip, tmp_path: Path) -> None:
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    outdir = tmp_path / "out"
    outdir.mkdir()
    for args, env, needle in _bad_cases(inputs, clip[0]):
        extra = ["--jsonl", str(outdir / "x.jsonl"), "--out", str(outdir / "x.mp4")]
        proc = _run(*args, *extra, env=env)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1, (args, proc.stderr)
        assert needle in lines[0], (args, lines[0])
        assert "Traceback" not in proc.stderr
        assert list(outdir.iterdir()) == [], args


def test_a_template_query_finds_the_object(clip, tmp_path: Path) -> None:
    path, truth = clip
    template = tmp_path / "cat.png"
    cv2.imwrite(str(template), cv2.cvtColor(scenes.patch("cat", 140), cv2.COLOR_RGB2BGR))
    jsonl = tmp_path / "tpl.jsonl"
    proc = _run(str(path), "--template", str(template), "--fast", "--max-frames", "10", "--jsonl", str(jsonl))
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert len(rows) == 10
    assert rows[-1]["state"] == "tracking"
    assert iou(Box(*rows[-1]["box"]), truth[9]) > 0.5
