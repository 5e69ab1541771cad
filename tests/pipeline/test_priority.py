"""Model threads below the fast path: per-thread niceness, inherited by threads created on a lowered one."""

from __future__ import annotations

import sys
import threading
from pathlib import Path
from typing import Any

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


def _in_thread(fn):  # type: ignore[no-untyped-def]
    out: list = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def test_a_raised_thread_runs_less_nice_where_permitted_and_says_so_where_not(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:

    from server.pipeline import priority

    before = thread_nice()
    assert before is not None

    def raised_and_child() -> tuple[int | None, int | None, int | None]:
        got = priority.raise_this_thread(3, "test fast path")
        return got, thread_nice(), _in_thread(thread_nice)

    got, own, child = _in_thread(raised_and_child)
    if got is None:  # this machine grants no lower nice: the refusal is the case below
        pytest.skip("no CAP_SYS_NICE or RLIMIT_NICE here")
    assert own == got == max(-20, before - 3)
    assert child == own  # the frame reader the vision loop opens inherits it
    assert thread_nice() == before

    warnings = _refused_twice(
        monkeypatch, caplog, "setpriority", "_warned", lambda: priority.raise_this_thread(3, "test fast path")
    )
    assert warnings[1:] == [None, None]
    assert "test fast path runs at nice" in warnings[0]
    assert "CAP_SYS_NICE" in warnings[0]


def test_a_raised_loop_thread_keeps_its_executor_at_the_starting_priority() -> None:
    import asyncio

    from server.loop_thread import LoopThread

    before = thread_nice()
    lt = LoopThread("test-flight", priority=2)
    lt.start()

    async def probe() -> tuple[int | None, int | None]:
        return thread_nice(), await asyncio.to_thread(thread_nice)

    try:
        loop_nice, pool_nice = _in_thread(lambda: asyncio.run(lt.run(probe())))
    finally:
        lt.stop()
    if loop_nice == before:
        pytest.skip("no CAP_SYS_NICE or RLIMIT_NICE here")
    assert loop_nice == max(-20, before - 2)
    assert pool_nice == before  # scores and files run at the priority the GCS started with


def test_the_fast_path_threads_carry_their_names_in_the_os() -> None:
    """name_this_thread: /proc/.../comm (what top -H and schedstat readers see) is the Python name."""
    from server.loop_thread import LoopThread
    from server.pipeline.priority import name_this_thread

    def comm(tid: int | str) -> str:
        return Path(f"/proc/self/task/{tid}/comm").read_text().strip()

    names: dict[str, str] = {}

    def named() -> None:
        name_this_thread()
        names["comm"] = comm(threading.get_native_id())

    t = threading.Thread(target=named, name="rtsp-source-with-a-long-name")
    t.start()
    t.join()
    assert names["comm"] == "rtsp-source-wit"  # Linux keeps 15 bytes
    assert Path("/proc/self/comm").read_text().strip() != "rtsp-source-wit"  # the caller's own name unchanged
    loop = LoopThread("flight")
    loop.start()
    try:
        tid = loop._thread.native_id
        for _ in range(100):
            if comm(tid) == "flight":
                break
            threading.Event().wait(0.01)
        assert comm(tid) == "flight"
    finally:
        loop.stop()


def test_a_realtime_fast_path_thread_runs_sched_rr_and_its_model_and_pool_threads_do_not(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import asyncio
    import os

    from server.loop_thread import LoopThread
    from server.pipeline import priority

    def realtime_with_children() -> tuple[bool, int, int, int]:
        got = priority.make_this_thread_realtime(3, "test rt")
        lowered = _in_thread(lambda: (priority.lower_this_thread(5), os.sched_getscheduler(0))[1])
        return got, os.sched_getscheduler(0), _in_thread(lambda: os.sched_getscheduler(0)), lowered

    got, own, child, lowered = _in_thread(realtime_with_children)
    if not got:
        pytest.skip("no CAP_SYS_NICE or RLIMIT_RTPRIO here")
    assert own == os.SCHED_RR
    assert child == os.SCHED_RR  # the frame reader (and its decoder threads) inherit it
    assert lowered == os.SCHED_OTHER  # a model worker created by it goes back to the normal policy
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the caller untouched

    lt = LoopThread("test-rt", realtime=3)
    lt.start()

    async def probe() -> tuple[int, int]:
        return os.sched_getscheduler(0), await asyncio.to_thread(os.sched_getscheduler, 0)

    try:
        loop_policy, pool_policy = _in_thread(lambda: asyncio.run(lt.run(probe())))
    finally:
        lt.stop()
    assert loop_policy == os.SCHED_RR
    assert pool_policy == os.SCHED_OTHER  # scores and files never run real-time

    warnings = _refused_twice(
        monkeypatch,
        caplog,
        "sched_setscheduler",
        "_warned_rt",
        lambda: priority.make_this_thread_realtime(3, "rt"),
    )
    assert warnings[1:] == [False, False]
    assert "cannot run real-time" in warnings[0]
    assert "RLIMIT_RTPRIO" in warnings[0]


def _refused_twice(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, call: str, warned: str, fn: Any
) -> list[Any]:
    """fn() twice on fresh threads with os.<call> refusing (EPERM): [the one WARNING, result 1, result 2];
    fails unless exactly one WARNING (once per what, not per call) was logged."""
    import os

    from server.pipeline import priority

    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, call, refuse)
    monkeypatch.setattr(priority, warned, set())
    with caplog.at_level("WARNING", logger="server.pipeline.priority"):
        results = [_in_thread(fn), _in_thread(fn)]
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 1, warnings
    return [warnings[0], *results]
