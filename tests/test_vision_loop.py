"""VisionLoop: the mission's vision thread, on real frame sources (an mp4 file, a GStreamer RTSP server).

The tracking session is a stub here (the real one is tested in tests/pipeline and end to end in
tests/test_server_e2e.py): it reports a box moving 2 px right per frame and a disc mask on its first frame.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from server.pipeline.errors import PipelineError, SourceError
from server.pipeline.source import FileSource, open_source
from server.pipeline.types import Box, Frame, Mask, TrackState, TrackStatus
from server.vision_loop import VisionLoop, VisionOutput, mask_outline
from tests.video_helpers import rtsp_server, write_test_video


def disc(h: int, w: int, cx: int, cy: int, r: int) -> np.ndarray:
    """HxW bool disc."""
    yy, xx = np.mgrid[:h, :w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def test_mask_outline_is_the_simplified_largest_contour() -> None:
    m = disc(240, 320, 100, 120, 60) | disc(240, 320, 280, 30, 5)
    pts = np.array(mask_outline(m, max_points=40))
    assert 4 <= len(pts) <= 40
    area = cv2.contourArea(pts.astype(np.float32).reshape(-1, 1, 2))
    assert area == pytest.approx(np.pi * 60**2, rel=0.05)
    assert np.abs(pts.mean(axis=0) - (100, 120)).max() < 3.0
    assert mask_outline(np.zeros((10, 10), bool)) is None


class StubSession:
    """Box tracking stand-in: TRACKING with a box moving 2 px/frame; a disc mask on the first frame."""

    def __init__(self, fail_on: int | None = None) -> None:
        self.n = 0
        self.fail_on = fail_on
        self.queries: list[Any] = []
        self.closed = False

    def update(self, frame: Frame) -> TrackState:
        self.n += 1
        if self.n == self.fail_on:
            raise RuntimeError("a bad frame")
        x = 40.0 + 2.0 * (self.n - 1)
        mask = Mask(disc(frame.height, frame.width, int(x) + 20, 70, 15), 0.9) if self.n == 1 else None
        box = Box(x, 50.0, x + 40.0, 90.0)
        return TrackState(frame.index, frame.t, TrackStatus.TRACKING, box=box, mask=mask)

    def set_queries(self, queries: list[Any], frame_index: int | None = None) -> None:
        self.queries, self.given_on = queries, frame_index

    def clear(self) -> None:
        self.queries = []

    def close(self) -> None:
        self.closed = True


class Collect:
    """on_output callback that keeps outputs and signals after n of them."""

    def __init__(self, n: int) -> None:
        self.items: list[VisionOutput] = []
        self.n = n
        self.done = threading.Event()

    def __call__(self, out: VisionOutput) -> None:
        self.items.append(out)
        if len(self.items) >= self.n:
            self.done.set()


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_test_video(tmp_path_factory.mktemp("video") / "v.mp4", frames=60, fps=60)


def _run(loop: VisionLoop, collect: Collect, timeout_s: float = 10.0) -> None:
    loop.start()
    try:
        assert collect.done.wait(timeout_s), f"only {len(collect.items)} outputs"
    finally:
        loop.stop()


def test_outputs_carry_the_track_and_the_outline_follows_the_box(video: Path) -> None:
    session = StubSession()
    collect = Collect(20)
    loop = VisionLoop(lambda: FileSource(video), lambda: session, collect)
    _run(loop, collect)
    assert loop.frame_size == (320, 240)
    indexes = [o.frame.index for o in collect.items]
    assert indexes == sorted(indexes)
    tracked = [o for o in collect.items if o.track is not None]  # frames before the session was built: None
    assert len(tracked) >= 10
    first, last = tracked[0], tracked[9]
    assert abs(first.wall_time - time.time()) < 10.0
    assert first.outline is not None
    assert last.outline is not None
    shift = np.array(last.outline).mean(axis=0) - np.array(first.outline).mean(axis=0)
    dx = last.track.box.x0 - first.track.box.x0  # type: ignore[union-attr]
    assert shift == pytest.approx((dx, 0.0), abs=1.0)
    assert session.closed


def test_a_failing_source_factory_is_retried_and_says_why(video: Path) -> None:
    calls = {"n": 0}

    def factory() -> FileSource:
        calls["n"] += 1
        if calls["n"] < 3:
            raise SourceError("camera unplugged")
        return FileSource(video)

    collect = Collect(3)
    errors: list[str | None] = []
    loop = VisionLoop(factory, StubSession, collect, retry_s=0.05)
    orig = loop._open_source

    def spy() -> Any:
        src = orig()
        errors.append(loop.source_error)
        return src

    loop._open_source = spy  # type: ignore[method-assign]
    _run(loop, collect)
    assert calls["n"] == 3
    assert errors[:2] == ["camera unplugged", "camera unplugged"]
    assert loop.source_error is None


def test_missing_models_leave_the_video_running(video: Path) -> None:
    def no_models() -> Any:
        raise FileNotFoundError("dino.onnx not installed")

    collect = Collect(5)
    loop = VisionLoop(lambda: FileSource(video), no_models, collect)
    _run(loop, collect)
    assert loop.models_ready.is_set()
    assert "dino.onnx not installed" in (loop.model_error or "")
    assert all(o.track is None for o in collect.items)
    with pytest.raises(PipelineError, match=r"dino\.onnx"):
        loop.set_queries([Box(1, 2, 30, 40)])


def test_a_frame_that_fails_does_not_stop_the_loop(video: Path) -> None:
    session = StubSession(fail_on=3)
    collect = Collect(12)
    loop = VisionLoop(lambda: FileSource(video), lambda: session, collect)
    _run(loop, collect)
    first = next(i for i, o in enumerate(collect.items) if o.track is not None)  # the session is built
    tracked = collect.items[first:]
    assert len(tracked) >= 4, f"only {len(tracked)} outputs once the session was built"
    assert all(o.track is not None for o in tracked), "a frame came out without its track"
    # The session's third update raised: that frame has no output, and the next ones carry on from it.
    assert [o.track.box.x0 for o in tracked[:4]] == [40.0, 42.0, 46.0, 48.0]  # type: ignore[union-attr]
    assert tracked[2].frame.index > tracked[1].frame.index + 1
    assert session.n >= len(tracked) + 1


@pytest.fixture
def rtsp_url() -> Iterator[str]:
    with rtsp_server(width=320, height=240, fps=30) as url:
        yield url


@pytest.mark.slow
def test_live_rtsp_frames_at_the_stream_rate(rtsp_url: str) -> None:
    collect = Collect(45)
    open_live: Callable[[], Any] = lambda: open_source(rtsp_url)  # noqa: E731
    loop = VisionLoop(open_live, StubSession, collect)
    t0 = time.monotonic()
    loop.start()
    try:
        assert collect.done.wait(15.0), f"only {len(collect.items)} frames"
        stats = loop.stats()
        assert stats is not None
        assert stats.connected
    finally:
        loop.stop()
    first = next(i for i, o in enumerate(collect.items) if o.frame.received_monotonic > t0)
    span = collect.items[-1].frame.received_monotonic - collect.items[first].frame.received_monotonic
    rate = (len(collect.items) - 1 - first) / span
    assert rate > 15.0, f"{rate:.1f} frames/s from a 30 fps stream"


class LostSession(StubSession):
    """StubSession that records mark_lost calls with the frame count they came before."""

    def __init__(self) -> None:
        super().__init__()
        self.lost: list[tuple[int, str]] = []

    def mark_lost(self, reason: str) -> None:
        self.lost.append((self.n, reason))


class ScriptedSource:
    """Frames with given (index, received_monotonic), served once `ready` is set (the session exists)."""

    def __init__(self, stamps: list[tuple[int, float]], ready: threading.Event) -> None:
        self.stamps, self.ready = list(stamps), ready
        self.image = np.zeros((48, 64, 3), np.uint8)

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        if not self.ready.wait(timeout_s) or not self.stamps:
            time.sleep(timeout_s)
            return None
        index, received = self.stamps.pop(0)
        return Frame(self.image, index, received, received)

    def close(self) -> None:
        pass


def test_a_break_in_the_video_drops_the_track_but_a_busy_loop_does_not() -> None:
    t0 = time.monotonic()
    stamps = [(i, t0 + i / 30) for i in range(10)]
    stamps.append((10, t0 + 9 / 30 + 1.5))  # the next frame 1.5 s late: the stream stopped
    stamps += [(i, stamps[-1][1] + (i - 10) / 30) for i in range(11, 20)]
    stamps.append((65, stamps[-1][1] + 1.5))  # 1.5 s later, but 45 frames arrived meanwhile: a busy loop
    session = LostSession()
    holder: dict[str, VisionLoop] = {}
    collect = Collect(len(stamps))
    loop = VisionLoop(lambda: ScriptedSource(stamps, holder["loop"].models_ready), lambda: session, collect)
    holder["loop"] = loop
    _run(loop, collect)
    assert session.lost == [(10, "no video for 1.5 s")]  # before the first frame after the break


class StallingSession(StubSession):
    """StubSession whose update on call `stall_on` takes `stall_s`."""

    def __init__(self, stall_on: int, stall_s: float) -> None:
        super().__init__()
        self.stall_on, self.stall_s = stall_on, stall_s

    def update(self, frame: Frame) -> TrackState:
        if self.n + 1 == self.stall_on:
            time.sleep(self.stall_s)
        return super().update(frame)


def test_a_slow_output_is_logged_with_where_the_time_went(
    video: Path, caplog: pytest.LogCaptureFixture
) -> None:
    collect = Collect(12)
    loop = VisionLoop(lambda: FileSource(video), lambda: StallingSession(6, 0.4), collect)
    with caplog.at_level("WARNING", logger="server.vision_loop"):
        _run(loop, collect)
    slow = [r.getMessage() for r in caplog.records if "slow output" in r.getMessage()]
    assert len(slow) == 1, slow
    update = slow[0].split("update ")[1].split(")")[0]  # "400 (cpu 1"
    update_ms, cpu_ms = int(update.split()[0]), int(update.split("cpu ")[1])
    assert update_ms >= 380, slow  # the stall is the session's, not the reader's
    assert cpu_ms < 100, slow  # and it slept: no CPU of this thread went into it
