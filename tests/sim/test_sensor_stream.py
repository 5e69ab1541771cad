"""The sensor camera's frames over the real RTSP stream: x264 holds its bitrate cap on them (real GStreamer,
read by PyAV), so the GCS sees the artefacts of a capped link, not a lossless picture."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import av
import numpy as np
import pytest

from sim.camera import DronePose, PinholeCamera
from sim.rtsp import RtspServer
from sim.scenario import load_scenario
from sim.sensor import SensorCamera
from sim.world import World


def _sensor_frames(count: int = 30) -> list[np.ndarray]:
    """Frames of the default camera over grass, the drone drifting and yawing (every frame differs)."""
    sc = load_scenario("turtle_sine")
    cam = SensorCamera(World(sc, grayscale=True), PinholeCamera(sc.camera), sc.camera.sensor, sc.lighting)
    poses = [DronePose(0.03 * i, 0.02 * i, -5.0, 2.0 * i, math.sin(i), -2.0) for i in range(count)]
    return [cam.render(p, i / 30.0)[0] for i, p in enumerate(poses)]


@contextmanager
def _serving(frames: list[np.ndarray], bitrate_kbps: int) -> Iterator[str]:
    stop = threading.Event()
    with RtspServer(port=0, bitrate_kbps=bitrate_kbps) as server:

        def feed() -> None:
            i = 0
            while not stop.wait(1.0 / server.fps):
                server.push(frames[i % len(frames)])
                i += 1

        thread = threading.Thread(target=feed, daemon=True)
        thread.start()
        try:
            yield server.url
        finally:
            stop.set()
            thread.join(2.0)


def _received_kbps(url: str, seconds: float = 3.0) -> float:
    """Mean bitrate (kbit/s) of the H.264 packets over `seconds` of stream time after the first 1 s."""
    sizes: list[tuple[float, int]] = []
    with av.open(url, options={"rtsp_transport": "tcp"}, timeout=(5, 5)) as container:
        stream = container.streams.video[0]
        for packet in container.demux(stream):
            if packet.pts is None:
                continue
            sizes.append((float(packet.pts * stream.time_base), packet.size))
            if sizes[-1][0] - sizes[0][0] > seconds + 1.0:
                break
    t0 = sizes[0][0] + 1.0  # skip the joining key frames (forced on PLAY)
    kept = [(t, n) for t, n in sizes if t >= t0]
    span = kept[-1][0] - kept[0][0]
    return sum(n for _, n in kept[:-1]) * 8.0 / span / 1000.0


@pytest.mark.slow
def test_h264_holds_its_bitrate_cap_on_sensor_frames() -> None:
    frames = _sensor_frames()
    rates = {}
    for cap in (600, 6000):
        with _serving(frames, cap) as url:
            rates[cap] = _received_kbps(url)
    # x264 CBR with a 600 ms VBV buffer: the mean over 3 s stays near the cap (25 %: rate-control slack)
    assert rates[600] <= 600 * 1.25
    # and the cap binds: the same noisy frames take far more when allowed
    assert rates[6000] > 2.0 * rates[600]
