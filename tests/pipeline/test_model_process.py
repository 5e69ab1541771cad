"""The models in their own process (server.pipeline.model_process), on the real installed models.

What crosses the boundary must come back as it would from the worker thread; the child's log lines must
reach the parent's loggers; a child that dies or cannot load its models is a clear error, never a hang.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Iterator
from multiprocessing.shared_memory import SharedMemory

import numpy as np
import pytest

from server.factory import build_detector, build_track_session
from server.pipeline.errors import ModelError
from server.pipeline.jobs import run_job
from server.pipeline.model_process import ModelProcess
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import appearance_crop
from server.pipeline.types import Box, Frame, TrackStatus
from server.settings import Settings, load_settings
from tests.pipeline.sim_scenes import sim_sequence


@pytest.fixture(scope="module")
def seq() -> list[tuple[np.ndarray, Box | None]]:
    """40 frames of apriltag_sine as a following drone sees them, with the tag's box."""
    return list(sim_sequence("apriltag_sine", 40))


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings()


@pytest.fixture(scope="module")
def models(settings: Settings) -> Iterator[ModelProcess]:
    logging.getLogger("server").setLevel(logging.DEBUG)  # the child takes the level it starts with
    proc = ModelProcess(settings)
    try:
        yield proc
    finally:
        proc.close()
        logging.getLogger("server").setLevel(logging.NOTSET)


def _acquire(seq: list, i: int) -> tuple[Frame, Box, object]:
    from server.pipeline.worker import Job

    image, box = seq[i]
    assert box is not None
    frame = Frame(image, i, i / 30.0)
    return frame, box, Job("acquire", 1, frame, queries=[box], box=box, max_area_px=1e9)


def test_a_job_in_the_model_process_answers_as_on_the_worker_thread(models, settings, seq) -> None:
    _, box, job = _acquire(seq, 5)
    there = models.run_job(job, TrackPolicy())
    here = run_job(job, build_detector(settings), TrackPolicy())
    assert there.error is None
    assert there.follow
    assert there.box == here.box == box.clipped(640, 480)
    assert (there.evidence, there.frame_index) == ("operator", 5)
    assert there.box_score == pytest.approx(here.box_score, abs=1e-5)
    assert there.box_score > 0.8
    np.testing.assert_allclose(there.box_descriptor, here.box_descriptor, atol=1e-5)
    np.testing.assert_allclose(there.negatives, here.negatives, atol=1e-5)


def test_the_model_processs_log_lines_reach_the_parents_loggers(models, seq, caplog) -> None:
    from server.pipeline.worker import Job

    image = seq[10][0]
    frame = Frame(image, 10, 10 / 30.0)
    anchor = appearance_crop(seq[0][0], seq[0][1])
    _, _, first = _acquire(seq, 0)
    query = models.run_job(first, TrackPolicy()).original
    job = Job("search", 1, frame, query_vec=query, accept=0.99, appearance=anchor, full=False)
    with caplog.at_level(logging.DEBUG, logger="server"):
        result = models.run_job(job, TrackPolicy())
    assert result.box is None  # nothing reaches a similarity of 0.99 without SAM
    lines = [
        r for r in caplog.records if r.name == "server.pipeline.jobs" and "search of frame 10" in r.message
    ]
    assert lines, [r.message for r in caplog.records]
    assert lines[0].processName == "tar-models"


def test_a_job_cancelled_before_it_runs_comes_back_empty(models, seq) -> None:
    _, _, job = _acquire(seq, 3)
    job.cancelled.set()
    result = models.run_job(job, TrackPolicy())
    assert (result.box, result.error, result.follow) == (None, None, False)


def test_a_model_process_that_dies_fails_its_job_and_starts_again_with_the_live_settings(
    settings, seq
) -> None:
    proc = ModelProcess(settings)
    try:
        first = proc.pid
        assert first is not None
        proc.threshold = 0.77  # as PUT /api/settings sets it on a running session
        send = proc._conn.send

        def send_then_die(msg: object) -> None:  # the job is sent, then the child is killed
            send(msg)
            os.kill(first, signal.SIGKILL)

        proc._conn.send = send_then_die
        _, _, job = _acquire(seq, 2)
        with pytest.raises(ModelError, match="ended during the acquire job of frame 2"):
            proc.run_job(job, TrackPolicy())
        _, _, again = _acquire(seq, 4)
        result = proc.run_job(again, TrackPolicy())
        assert proc.pid not in (None, first)
        assert result.box is not None
        assert result.error is None
        assert proc.threshold == 0.77  # the operator's setting outlives the restart
    finally:
        proc.close()


def test_a_job_sent_to_a_child_that_already_died_is_the_same_clear_error(settings, seq) -> None:
    proc = ModelProcess(settings)
    try:
        proc._proc.kill()
        proc._proc.wait(10)
        proc._proc.poll = lambda: None  # as if it died between the liveness look and the send
        _, _, job = _acquire(seq, 1)
        with pytest.raises(ModelError, match="ended during the acquire job of frame 1"):
            proc.run_job(job, TrackPolicy())
    finally:
        proc.close()


def test_a_missing_model_file_is_the_loaders_own_error_from_the_model_process(tmp_path) -> None:
    broken = load_settings(models={"dino_path": tmp_path / "nothing.onnx"})
    t0 = time.monotonic()
    with pytest.raises(ModelError, match=r"dino_path = \S+nothing\.onnx does not exist \(fix the setting"):
        ModelProcess(broken)
    assert time.monotonic() - t0 < 60


def test_close_ends_the_child_and_frees_its_shared_memory(settings, seq) -> None:
    proc = ModelProcess(settings)
    _, _, job = _acquire(seq, 1)
    proc.run_job(job, TrackPolicy())
    pid, names = proc.pid, [proc._flag.name, proc._shm.name]
    proc.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    for name in names:
        with pytest.raises(FileNotFoundError):
            SharedMemory(name=name)
    with pytest.raises(ModelError, match="closed"):
        proc.run_job(job, TrackPolicy())
    proc.close()  # a second close (the vision loop's stop, then the session's exit) does nothing


def test_the_gcss_session_tracks_a_box_with_its_models_in_their_own_process(settings, seq) -> None:
    assert settings.models.process  # the GCS's default
    with build_track_session(settings) as session:
        assert isinstance(session.detector, ModelProcess)
        session.set_queries([seq[0][1]])
        states = []
        for i, (image, _) in enumerate(seq):
            states.append(session.update(Frame(image, i, i / 30.0)))
            session.wait_worker(30.0)
        pid = session.detector.pid
    assert states[-1].state == TrackStatus.TRACKING
    assert states[-1].phase == "tracking"
    assert states[-1].score > 0.9
    with pytest.raises(ProcessLookupError):  # the session owns its model process
        os.kill(pid, 0)


def test_the_factory_closes_a_model_process_it_built_for_a_refused_session(monkeypatch) -> None:
    import server.factory as factory
    import server.pipeline.model_process as model_process

    closed: list[str] = []

    class Fake:
        def __init__(self, settings: object, name: str = "built") -> None:
            self.name = name

        def close(self) -> None:
            closed.append(self.name)

    def refuse(*args: object, **kwargs: object) -> None:
        raise ValueError("refused")

    monkeypatch.setattr(model_process, "ModelProcess", Fake)
    monkeypatch.setattr(factory, "TrackSession", refuse)
    with pytest.raises(ValueError, match="refused"):
        factory.build_track_session(load_settings())
    assert closed == ["built"]
    with pytest.raises(ValueError, match="refused"):
        factory.build_track_session(load_settings(), Fake(None, "given"))
    assert closed == ["built"]  # the caller's own detector is the caller's to close
