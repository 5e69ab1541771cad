"""Model threads below the fast path: per-thread niceness, inherited by threads created on a lowered one."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from server.pipeline.priority import call_lowered, lower_this_thread, thread_nice
from server.pipeline.types import Frame
from server.pipeline.worker import Job, Result, Worker

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice is Linux's")


def test_a_lowered_thread_and_the_threads_it_creates_run_nicer_and_the_caller_does_not_change() -> None:
    before = thread_nice()
    assert before is not None

    def make_child() -> tuple[int | None, int | None]:
        child: list[int | None] = []
        t = threading.Thread(target=lambda: child.append(thread_nice()))
        t.start()
        t.join()
        return thread_nice(), child[0]

    own, child = call_lowered(make_child, 5)
    assert own == min(19, before + 5)
    assert child == own  # onnxruntime's intra-op threads, created on that thread, inherit it
    assert thread_nice() == before
    assert lower_this_thread(0) is None


def test_call_lowered_raises_what_the_call_raised() -> None:
    def fail() -> None:
        raise ValueError("model file is corrupt")

    with pytest.raises(ValueError, match="corrupt"):
        call_lowered(fail, 3)


def test_the_worker_thread_runs_its_jobs_nicer() -> None:
    base = thread_nice()
    assert base is not None
    seen: list[int | None] = []

    def run(job: Job) -> Result:
        seen.append(thread_nice())
        return Result(job.kind, job.generation, job.frame.index, 0.0)

    worker = Worker(run, nice=7)
    try:
        worker.submit(Job("check", 0, Frame(np.zeros((4, 4, 3), np.uint8), 0, 0.0)))
        assert worker.wait_idle(10.0)
    finally:
        worker.stop()
    assert seen == [min(19, base + 7)]


def test_model_threads_leave_the_fast_path_a_core_unless_set() -> None:
    from server.pipeline.runtime import model_threads

    assert model_threads(None, cores=2) == 1
    assert model_threads(None, cores=8) == 7
    assert model_threads(None, cores=1) == 1  # one core: the models still run
    assert model_threads(3, cores=2) == 3  # the operator's setting wins
