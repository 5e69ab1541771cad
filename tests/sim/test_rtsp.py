"""The simulator's RTSP server: real GStreamer, checked by real clients (ffprobe, PyAV)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

import sim.rtsp
from sim.pattern import draw_counter, pattern_frame, read_counter
from sim.rtsp import RtspError, RtspServer
from tests.video_helpers import FedServer, rtsp_server


@pytest.mark.parametrize("value", [0, 1, 255, 1234, 40000, 65535])
def test_counter_bar_code_round_trips(value: int) -> None:
    image = pattern_frame(7)
    draw_counter(image, value)
    assert read_counter(image) == value


def test_counter_bar_code_survives_noise_and_rejects_a_torn_strip() -> None:
    rng = np.random.default_rng(0)
    image = pattern_frame(321)
    noisy = np.clip(image.astype(int) + rng.normal(0, 25, image.shape), 0, 255).astype(np.uint8)
    assert read_counter(noisy) == 321
    torn = image.copy()
    torn[:, :320] = 128
    assert read_counter(torn) is None


def test_pattern_frame_moves() -> None:
    a, b = pattern_frame(0, 320, 240), pattern_frame(5, 320, 240)
    assert a.shape == (240, 320, 3)
    assert a.dtype == np.uint8
    assert np.abs(a[30:].astype(int) - b[30:]).mean() > 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"width": 641}, "even"), ({"height": 8}, "16x16"), ({"fps": 0}, "fps")]
)
def test_server_rejects_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(RtspError, match=match):
        RtspServer(**kwargs)


def test_missing_gstreamer_plugin_names_the_debian_package(monkeypatch: pytest.MonkeyPatch) -> None:
    import gi

    gi.require_version("Gst", "1.0")
    from gi.repository import Gst

    real_find = Gst.ElementFactory.find
    monkeypatch.setattr(
        Gst.ElementFactory, "find", lambda name: None if name == "x264enc" else real_find(name)
    )
    with pytest.raises(RtspError, match=r"gstreamer1\.0-plugins-ugly"):
        RtspServer(port=0).start()


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(RtspError, match=f"cannot listen on 127.0.0.1:{port}"):
            RtspServer(port=port).start()


def test_push_checks_the_frame_and_drops_it_without_clients() -> None:
    with RtspServer(width=320, height=240, port=0) as server:
        assert server.port > 0
        assert server.url == f"rtsp://127.0.0.1:{server.port}/live"
        assert server.push(pattern_frame(0, 320, 240)) is False
        with pytest.raises(RtspError, match="240x320x3 uint8"):
            server.push(np.zeros((240, 320), np.uint8))


def test_stop_frees_the_port() -> None:
    server = RtspServer(port=0).start()
    port = server.port
    server.stop()
    with socket.socket() as again:
        again.bind(("127.0.0.1", port))
    with RtspServer(port=port) as second:
        assert second.port == port


@pytest.mark.slow
def test_pattern_command_is_read_by_ffprobe() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "sim.rtsp", "--pattern", "--port", str(port), "--duration", "6"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = f"rtsp://127.0.0.1:{port}/live"
        assert url in line
        probe = subprocess.run(
            ["ffprobe", "-v", "error", "-rtsp_transport", "tcp", "-show_entries",
             "stream=codec_name,width,height,avg_frame_rate", "-of", "json", url],
            capture_output=True, text=True, timeout=10, check=True,
        )  # fmt: skip
        (stream,) = json.loads(probe.stdout)["streams"]
        assert (stream["codec_name"], stream["width"], stream["height"]) == ("h264", 640, 480)
        assert stream["avg_frame_rate"] == "30/1"
    finally:
        proc.terminate()
        proc.wait(5)


@pytest.mark.slow
def test_pyav_reads_the_stream_at_30_fps_with_intact_frames() -> None:
    with rtsp_server(port=0) as url:
        opened = time.monotonic()
        with av.open(url, options={"rtsp_transport": "tcp"}, timeout=(5, 5)) as container:
            frames = []
            for frame in container.decode(video=0):
                frames.append((time.monotonic(), frame.to_ndarray(format="rgb24")))
                if len(frames) == 46:
                    break
    assert frames[0][0] - opened < 3.0
    span = frames[-1][0] - frames[15][0]
    assert 30 / span >= 25
    counters = [read_counter(img) for _, img in frames]
    assert None not in counters
    assert np.all(np.diff(counters) >= 1)
    assert np.mean(np.diff(counters) == 1) > 0.9
    assert frames[0][1].shape == (480, 640, 3)


def test_each_frame_is_reported_when_it_leaves_the_encoder() -> None:
    """on_sent: every frame a client decoded was reported sent after its push and before its receipt."""
    sent: dict[int, float] = {}
    with FedServer(port=0, on_sent=lambda n, t: sent.setdefault(n, t)) as fed:
        with av.open(fed.url, options={"rtsp_transport": "tcp"}, timeout=(5, 5)) as container:
            got = []
            for frame in container.decode(video=0):
                got.append((time.time(), read_counter(frame.to_ndarray(format="rgb24"))))
                if len(got) == 40:
                    break
        pushed = dict(fed.pushed_wall)
    for received, n in got:
        assert n is not None
        assert n in sent, (n, sorted(sent)[:5])
        assert pushed[n] <= sent[n] <= received
    # frames are reported in the order they were pushed, each once (a frame appsrc's full queue dropped
    # is neither reported nor decoded)
    assert [sent[n] for n in sorted(sent)] == sorted(sent.values())
    decoded = [n for _, n in got]
    assert [n for n in sorted(sent) if decoded[0] <= n <= decoded[-1]] == decoded  # type: ignore[operator]


def test_main_without_pattern_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        sim.rtsp.main([])
    assert exc.value.code == 2
    assert "--pattern" in capsys.readouterr().err


def test_the_encoder_and_sender_threads_run_real_time_where_permitted() -> None:
    """realtime=N: GStreamer's threads (appsrc's streaming thread that converts, encodes and payloads, the
    RTSP stream's and its pools) and the GLib loop that writes the sockets run SCHED_RR N (a camera's own
    hardware); the thread that renders and pushes does not."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        pytest.skip("no CAP_SYS_NICE or RLIMIT_RTPRIO here")
    server = RtspServer(port=0, realtime=4)
    server.start()
    stop = threading.Event()

    def feed() -> None:
        i = 0
        while not stop.is_set():
            server.push(pattern_frame(i), i)
            i += 1
            stop.wait(1 / 30)

    pusher = threading.Thread(target=feed, daemon=True)
    pusher.start()
    try:
        with av.open(server.url, options={"rtsp_transport": "tcp"}, timeout=(5, 5)) as container:
            for n, _ in enumerate(container.decode(video=0)):
                if n == 10:
                    break
        time.sleep(0.7)  # one promotion round after the client's threads started
        comms = {
            int(t): Path(f"/proc/self/task/{t}/comm").read_text().strip()
            for t in os.listdir("/proc/self/task")
        }
        streaming = {
            c: os.sched_getscheduler(t) for t, c in comms.items() if ":" in c or c.startswith("pool-")
        }
        loop_tid = server._thread.native_id  # type: ignore[union-attr]
        assert set(streaming.values()) == {os.SCHED_RR}, streaming
        assert os.sched_getscheduler(loop_tid) == os.SCHED_RR
        assert os.sched_getparam(loop_tid).sched_priority == 4
        assert os.sched_getscheduler(pusher.native_id) == os.SCHED_OTHER  # type: ignore[arg-type]
    finally:
        stop.set()
        pusher.join(2.0)
        server.stop()
