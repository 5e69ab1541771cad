"""Frame sources through the real parts: GStreamer RTSP server -> PyAV reader, mp4 files written by PyAV."""

from __future__ import annotations

import itertools
import logging
import re
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.pipeline.errors import SourceError
from server.pipeline.source import (
    BACKOFF_MAX_S,
    FileSource,
    FrameSource,
    RtspSource,
    SourceStats,
    open_source,
)
from server.pipeline.types import Frame
from sim.pattern import read_counter
from tests.video_helpers import FedServer, write_test_video


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(pred, timeout_s: float, step_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


def _count_frames(source: RtspSource, seconds: float, out: list[Frame]) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frame = source.read(timeout_s=0.5)
        if frame is not None:
            out.append(frame)


@pytest.fixture(scope="module")
def fed() -> Iterator[FedServer]:
    with FedServer(width=640, height=480, fps=30.0) as server:
        yield server


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_test_video(tmp_path_factory.mktemp("video") / "clip.mp4", frames=30, fps=30)


@pytest.mark.slow
def test_two_rtsp_readers_each_get_30_fps(fed: FedServer) -> None:
    with RtspSource(fed.url) as a, RtspSource(fed.url) as b:
        assert a.read(timeout_s=5) is not None
        assert b.read(timeout_s=5) is not None
        got: dict[str, list[Frame]] = {"a": [], "b": []}
        threads = [
            threading.Thread(target=_count_frames, args=(s, 2.0, got[k])) for k, s in (("a", a), ("b", b))
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for frames in got.values():
            assert len(frames) / 2.0 >= 25
            assert frames[-1].image.shape == (480, 640, 3)
            assert frames[-1].image.dtype.name == "uint8"
            counters = [read_counter(f.image) for f in frames]
            assert all(c is not None for c in counters)
            assert counters == sorted(counters)
            assert [f.index for f in frames] == sorted({f.index for f in frames})
        stats = a.stats()
        assert stats.connected
        assert stats.error is None
        assert stats.fps >= 25
        assert stats.last_frame_age_s is not None
        assert stats.last_frame_age_s < 0.5


@pytest.mark.slow
def test_slow_consumer_gets_the_latest_frame_not_a_backlog(fed: FedServer) -> None:
    with RtspSource(fed.url) as source:
        assert source.read(timeout_s=5) is not None
        dropped_before = source.stats().dropped
        time.sleep(0.6)
        frame = source.read(timeout_s=1)
        assert frame is not None
        counter = read_counter(frame.image)
        assert counter is not None
        # The frame returned after a 0.6 s stall is at most a few frames behind what the server last pushed.
        assert (fed.pushed - 1 - counter) % 65536 <= 6
        assert time.monotonic() - frame.received_monotonic < 0.1
        assert source.stats().dropped - dropped_before >= 10


@pytest.mark.slow
def test_rtsp_source_reconnects_after_the_server_restarts(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="server.pipeline.source")
    port = _free_port()
    server = FedServer(port=port, width=320, height=240).start()
    source = RtspSource(server.url, timeout_s=1.0)
    try:
        assert source.read(timeout_s=5) is not None
        server.stop()
        assert _wait_for(lambda: not source.stats().connected, 3.0)
        assert _wait_for(lambda: source.stats().reconnects >= 2, 4.0)
        assert source.stats().error is not None
        server = FedServer(port=port, width=320, height=240).start()
        restarted = time.monotonic()
        frame = None
        # the reader may have just begun its longest backoff; then one open that can meet the server's
        # pipeline still starting (its timeout), a second, and the first frame (the suite's load: 6 s missed)
        end = restarted + BACKOFF_MAX_S + 2 * 1.0 + 1.0
        while time.monotonic() < end and (frame is None or frame.received_monotonic < restarted):
            frame = source.read(timeout_s=0.5)
        assert frame is not None
        assert frame.received_monotonic > restarted
        stats = source.stats()
        assert stats.connected
        assert stats.error is None
        assert stats.reconnects >= 2
        said = [r.getMessage() for r in caplog.records]
        # the log tells the drop and the return, and a retry that fails the same way is not said again
        assert any("(retrying)" in m for m in said), said
        assert sum("frames arriving again" in m for m in said) == 1, said
        assert len(said) < 2 + stats.reconnects, said
    finally:
        source.close()
        server.stop()


@pytest.mark.slow
def test_rtsp_source_with_nothing_listening_does_not_hang() -> None:
    started = time.monotonic()
    source = RtspSource(f"rtsp://127.0.0.1:{_free_port()}/live", timeout_s=1.0)
    assert source.read(timeout_s=0.5) is None
    assert _wait_for(lambda: source.stats().reconnects >= 1, 3.0)
    stats = source.stats()
    assert not stats.connected
    assert stats.frames == 0
    assert stats.last_frame_age_s is None
    assert stats.error is not None
    assert "cannot open" in stats.error
    source.close()
    assert time.monotonic() - started < 5.0


@pytest.mark.slow
def test_rtsp_source_times_out_on_a_server_that_never_answers() -> None:
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        port = silent.getsockname()[1]
        source = RtspSource(f"rtsp://127.0.0.1:{port}/live", timeout_s=1.0)
        assert _wait_for(lambda: source.stats().error is not None, 4.0)
        assert not source.stats().connected
        closing = time.monotonic()
        source.close()
        assert time.monotonic() - closing < 3.0


def test_file_source_fast_reads_every_frame_in_order(clip: Path) -> None:
    with FileSource(clip, paced=False) as source:
        assert isinstance(source, FrameSource)
        frames = []
        while (frame := source.read()) is not None:
            frames.append(frame)
        assert source.eof
        assert source.read() is None
    assert [f.index for f in frames] == list(range(30))
    assert [read_counter(f.image) for f in frames] == list(range(30))
    assert frames[0].image.shape == (240, 320, 3)
    assert frames[-1].t == pytest.approx(29 / 30, abs=0.02)
    assert source.stats().dropped == 0
    assert source.stats().frames == 30


def test_file_source_paced_runs_at_the_file_rate(clip: Path) -> None:
    with FileSource(clip, paced=True) as source:
        started = time.monotonic()
        frames = []
        while (frame := source.read(timeout_s=1.0)) is not None:
            frames.append(frame)
        elapsed = time.monotonic() - started
    assert elapsed == pytest.approx(29 / 30, abs=0.25)
    assert len(frames) >= 25
    assert [f.index for f in frames] == sorted({f.index for f in frames})
    assert source.stats().frames + source.stats().dropped == 30


def test_file_source_paced_drops_frames_for_a_slow_consumer(clip: Path) -> None:
    with FileSource(clip, paced=True) as source:
        frames = []
        while (frame := source.read(timeout_s=1.0)) is not None:
            frames.append(frame)
            time.sleep(0.1)
        stats = source.stats()
    assert 5 <= len(frames) <= 15
    assert stats.dropped >= 15
    assert stats.dropped + len(frames) == 30
    assert all(read_counter(f.image) == f.index for f in frames)
    assert all(b.index > a.index for a, b in itertools.pairwise(frames))


def test_file_source_read_timeout_returns_none_before_the_next_frame(tmp_path: Path) -> None:
    path = write_test_video(tmp_path / "slow.mp4", frames=3, fps=2)
    with FileSource(path) as source:
        assert source.read(timeout_s=0.1) is not None
        assert source.read(timeout_s=0.1) is None
        assert not source.eof
        frame = source.read(timeout_s=1.0)
        assert frame is not None
        assert frame.index == 1


@pytest.mark.parametrize(
    ("content", "name"),
    [(b"not a video at all\n" * 100, "text.mp4"), (b"", "empty.mp4"), (None, "missing.mp4")],
)
def test_file_source_unreadable_raises_source_error(tmp_path: Path, content: bytes | None, name: str) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(SourceError, match=re.escape(name)):
        FileSource(path)


def test_file_source_truncated_file_raises_source_error(clip: Path, tmp_path: Path) -> None:
    broken = tmp_path / "truncated.mp4"
    broken.write_bytes(clip.read_bytes()[:300])
    with pytest.raises(SourceError, match=r"truncated\.mp4"):
        FileSource(broken)


def test_open_source_picks_the_source_by_spec(clip: Path) -> None:
    with open_source(str(clip), paced=False) as source:
        assert isinstance(source, FileSource)
        assert not source.paced
    rtsp = open_source(f"rtsp://127.0.0.1:{_free_port()}/live")
    try:
        assert isinstance(rtsp, RtspSource)
        assert isinstance(rtsp.stats(), SourceStats)
    finally:
        rtsp.close()


@pytest.mark.parametrize("spec", ["no/such/video.mp4", "http://example.com/x.mp4", "99"])
def test_open_source_bad_spec_raises_one_line_source_error(spec: str) -> None:
    with pytest.raises(SourceError) as err:
        open_source(spec)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"transport": "sctp"}, "transport"), ({"timeout_s": 0}, "timeout")]
)
def test_rtsp_source_rejects_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(SourceError, match=match):
        RtspSource("rtsp://127.0.0.1:1/live", **kwargs)
