"""`tar-sim`: the loop in-process, bad input, and the real command read through RTSP, JSONL and UDP."""

from __future__ import annotations

import itertools
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from mavudp.link import free_udp_port
from server.pipeline.track import iou
from server.pipeline.types import Box
from sim.cli import main, run_loop
from sim.scenario import load_scenario
from sim.truth import TruthPublisher

# A tag small enough to be seen whole by the camera of the landed drone (0.1 m above the ground).
GROUND_TAG = """
description: a 5 cm AprilTag under the landed drone
target: {kind: apriltag, tag_id: 4, size_m: 0.05}
camera: {noise_std: 0.0}
"""


@dataclass
class _State:
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, -5.0)
    yaw_deg: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0


class _FakeVehicle:
    def start(self) -> None: ...
    def stop(self) -> None: ...
    def state(self) -> _State:
        return _State()


class _Sink:
    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []

    def push(self, image: np.ndarray, frame: int | None = None) -> bool:
        self.frames.append(image)
        return True


def test_loop_renders_and_publishes_at_the_frame_rate(tmp_path: Path) -> None:
    sink, path = _Sink(), tmp_path / "truth.jsonl"
    with TruthPublisher(path, None) as truth:
        n = run_loop(load_scenario("apriltag_sine"), _FakeVehicle(), truth, threading.Event(), fps=10.0,
                     video=sink, duration_s=1.0)  # fmt: skip
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert 5 <= n <= 11
    assert len(records) == len(sink.frames) == n
    assert sink.frames[0].shape == (480, 640, 3)
    assert [r["frame"] for r in records] == list(range(n))
    assert all(b["t"] > a["t"] for a, b in itertools.pairwise(records))
    assert records[0]["visible"] is True
    assert records[0]["drone"]["d"] == -5.0


def test_loop_stops_when_asked() -> None:
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    started = time.monotonic()
    with TruthPublisher(None, None) as truth:
        run_loop(load_scenario("apriltag_sine"), _FakeVehicle(), truth, stop, fps=30.0)
    assert time.monotonic() - started < 2.0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", "apriltag_sine", "--fps", "0"], "--fps 0.0 is outside"),
        (["--scenario", "apriltag_sine", "--truth-udp", "nowhere"], "must be HOST:PORT"),
        (["--scenario", "apriltag_sine", "--duration", "-1"], "must be positive"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], match: str, capsys: pytest.CaptureFixture) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err
    assert err.count("\n") == 1
    assert err.startswith("tar-sim: error: ")


def _start(args: list[str]) -> tuple[subprocess.Popen[str], dict[str, str]]:
    cmd = [sys.executable, "-c", "import sys; from sim.cli import main; sys.exit(main())", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    info: dict[str, str] = {}
    assert proc.stdout is not None
    while "truth" not in info:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError(f"tar-sim ended early: {proc.stderr.read() if proc.stderr else ''}")
        key, _, value = line.partition(": ")
        info[key] = value.strip()
    return proc, info


def _read_rtsp(url: str, count: int) -> list[np.ndarray]:
    with av.open(url, options={"rtsp_transport": "tcp"}, timeout=(5, 5)) as container:
        frames = []
        for frame in container.decode(video=0):
            frames.append(frame.to_ndarray(format="rgb24"))
            if len(frames) == count:
                return frames
    return frames


def _tag_box(image: np.ndarray, tag_id: int) -> tuple[float, ...] | None:
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), cv2.aruco.DetectorParameters()
    )
    corners, ids, _ = detector.detectMarkers(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
    if ids is None or tag_id not in ids.ravel():
        return None
    c = corners[list(ids.ravel()).index(tag_id)][0].astype(float)
    c = c.mean(axis=0) + (c - c.mean(axis=0)) * 10.0 / 8.0  # out to the white border
    return (*c.min(axis=0), *c.max(axis=0))


def _iou(a: tuple[float, ...], b: list[float]) -> float:
    return iou(Box(*a), Box(*b))


@pytest.mark.slow
def test_tar_sim_streams_video_truth_file_and_udp(tmp_path: Path) -> None:
    scenario, truth_path = tmp_path / "ground_tag.yaml", tmp_path / "truth.jsonl"
    sent_path = tmp_path / "sent.jsonl"
    scenario.write_text(GROUND_TAG)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)
        udp = "{}:{}".format(*rx.getsockname())
        mav = f"udpout:127.0.0.1:{free_udp_port()}"
        proc, info = _start(["--scenario", str(scenario), "--mavlink", mav, "--rtsp-port", "0",
                             "--truth", str(truth_path), "--truth-udp", udp, "--duration", "6",
                             "--frames-log", str(sent_path)])  # fmt: skip
        try:
            assert info["mavlink"] == mav
            assert info["video"].startswith("rtsp://127.0.0.1:")
            assert info["video"].endswith("/live")
            frames = _read_rtsp(info["video"], 15)
            datagrams = [json.loads(rx.recv(65536)) for _ in range(10)]
            assert proc.wait(timeout=20) == 0
        finally:
            proc.kill()
    assert len(frames) == 15
    assert frames[-1].shape == (480, 640, 3)
    records = [json.loads(line) for line in truth_path.read_text().splitlines()]
    assert len(records) >= 0.5 * 30 * 6  # 30 fps for 6 s, on a busy machine
    assert [r["frame"] for r in records] == list(range(len(records)))
    assert {d["frame"] for d in datagrams} <= {r["frame"] for r in records}
    last = records[-1]
    assert last["visible"] is True
    assert last["drone"]["d"] == pytest.approx(0.0, abs=0.05)
    seen = _tag_box(frames[-1], 4)
    assert seen is not None
    assert _iou(seen, last["target_box"]) > 0.85
    # --frames-log: frames that left the encoder while the client watched, each after its truth record
    # (stamped after the push) minus the push itself, in frame order
    sent = [json.loads(line) for line in sent_path.read_text().splitlines()]
    assert len(sent) >= 15
    stamps = {r["frame"]: r["stamp"] for r in records}
    assert [s["frame"] for s in sent] == sorted(s["frame"] for s in sent)
    assert all(0.0 <= s["sent"] - stamps[s["frame"]] + 0.05 < 1.0 for s in sent), sent[:3]


@pytest.mark.slow
def test_tar_sim_exits_cleanly_on_sigterm_without_video() -> None:
    mav = f"udpout:127.0.0.1:{free_udp_port()}"
    proc, info = _start(["--scenario", "apriltag_sine", "--mavlink", mav, "--no-video", "--truth-udp", "off"])
    try:
        assert info["video"].startswith("off")
        assert info["truth"] == "off"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        out = proc.stdout.read() if proc.stdout else ""
        assert "stopped after" in out
    finally:
        proc.kill()
