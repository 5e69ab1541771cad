"""Test helpers: a real RTSP server fed with test frames, and short test videos written with PyAV.

    with rtsp_server(lambda i: pattern_frame(i)) as url:
        ...  # read url with ffprobe, PyAV, RtspSource

Frames carry their index as a bar code (`sim.pattern.read_counter`) when made by `pattern_frame`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import av
import numpy as np

from sim.pattern import pattern_frame
from sim.rtsp import RtspServer

FramesFn = Callable[[int], np.ndarray]


class FedServer:
    """An RtspServer plus a thread that pushes frames_fn(i) at the server's fps.

    Args:
        frames_fn: frame index -> HxWx3 uint8 RGB of the server's size.
        port: RTSP port, 0 for a free one.
        width, height, fps, path: as for RtspServer.
    """

    def __init__(
        self,
        frames_fn: FramesFn | None = None,
        *,
        port: int = 0,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        path: str = "/live",
        on_sent: Callable[[int, float], None] | None = None,
    ) -> None:
        self.frames_fn = frames_fn or (lambda i: pattern_frame(i, width, height))
        self.server = RtspServer(width=width, height=height, fps=fps, port=port, path=path, on_sent=on_sent)
        self.pushed = 0
        self.sent_monotonic: dict[int, float] = {}
        self.pushed_wall: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> FedServer:
        self.server.start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._feed, daemon=True, name="rtsp-feed")
        self._thread.start()
        return self

    def _feed(self) -> None:
        period = 1.0 / self.server.fps
        start = time.monotonic()
        while not self._stop.is_set():
            image = self.frames_fn(self.pushed)
            self.sent_monotonic[self.pushed] = time.monotonic()
            self.pushed_wall[self.pushed] = time.time()
            self.server.push(image, self.pushed)
            self.pushed += 1
            self._stop.wait(max(0.0, start + self.pushed * period - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.server.stop()

    def __enter__(self) -> FedServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextmanager
def rtsp_server(frames_fn: FramesFn | None = None, port: int = 0, **kwargs: object) -> Iterator[str]:
    """Serve frames_fn(i) (default: the counter test pattern) over RTSP; yields the rtsp:// URL."""
    with FedServer(frames_fn, port=port, **kwargs) as fed:  # type: ignore[arg-type]
        yield fed.url


def write_test_video(
    path: Path, frames: int = 30, *, width: int = 320, height: int = 240, fps: int = 30
) -> Path:
    """Write an H.264 mp4 of pattern_frame(0..frames-1) with PyAV; returns path."""
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"preset": "ultrafast", "crf": "18"}
        for i in range(frames):
            frame = av.VideoFrame.from_ndarray(pattern_frame(i, width, height), format="rgb24")
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))
    return path
