"""StallWatch on a real thread that blocks: the log names where it waits, once, and when it goes on."""

from __future__ import annotations

import logging
import threading
import time

import pytest

from server.stall_watch import StallWatch


def _loop(watch: list[StallWatch], release: threading.Event, stop: threading.Event) -> None:
    while not stop.is_set():
        watch[0].beat()
        blocked_in_this_call(release)


def blocked_in_this_call(release: threading.Event) -> None:
    release.wait()
    release.clear()


def _watched(waiting: bool) -> tuple[StallWatch, threading.Event, threading.Event, threading.Thread]:
    release, stop, holder = threading.Event(), threading.Event(), []  # type: ignore[var-annotated]
    thread = threading.Thread(target=_loop, args=(holder, release, stop), daemon=True)
    watch = StallWatch(thread, "test loop", lambda: waiting, after_s=0.3, every_s=0.05)
    holder.append(watch)
    thread.start()
    watch.start()
    return watch, release, stop, thread


def _wait_for(caplog: pytest.LogCaptureFixture, text: str, timeout_s: float = 3.0) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [r.getMessage() for r in caplog.records if text in r.getMessage()]
        if found:
            return found
        time.sleep(0.02)
    return []


def test_a_stall_is_said_once_with_where_the_thread_waits_and_when_it_ends(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="server.stall_watch")
    watch, release, stop, thread = _watched(waiting=True)
    try:
        said = _wait_for(caplog, "nothing done for")
        assert said, "no stall reported for a thread blocked 3 s while its input waits"
        assert "blocked_in_this_call" in said[0], said[0]
        time.sleep(0.4)  # more checks while still stalled: no second report
        assert len([r for r in caplog.records if "nothing done for" in r.getMessage()]) == 1
        release.set()
        back = _wait_for(caplog, "going again after")
        assert back, "the end of the stall was not said"
        assert "test loop" in back[0], back
    finally:
        stop.set()
        release.set()
        watch.stop()
        thread.join(2.0)


def test_a_thread_idle_for_want_of_input_is_not_a_stall(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="server.stall_watch")
    watch, release, stop, thread = _watched(waiting=False)
    try:
        time.sleep(0.8)
        assert not watch.check()
        assert [r.getMessage() for r in caplog.records] == []
    finally:
        stop.set()
        release.set()
        watch.stop()
        thread.join(2.0)
