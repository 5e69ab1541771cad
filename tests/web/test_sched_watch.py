"""How the e2e test tells the camera's watchdog events from the GCS's: SchedWatch on real threads of this
process (real /proc schedstat), and watchdog_causes on a real frames log."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

from server.pipeline.priority import name_this_thread
from tests.web.e2e_helpers import TruthLog, watchdog_causes
from tests.web.sched_watch import SchedWatch

READER = "me:rd"


def _in_thread(name: str, body: Callable[[], None]) -> threading.Thread:
    def run() -> None:
        name_this_thread(name)
        body()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _spin(seconds: float) -> Callable[[], None]:
    def body() -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            sum(range(1000))  # Python bytecode: holds the GIL but for its switch interval

    return body


def _watched(
    *bodies: tuple[str, Callable[[], None]], seconds: float = 0.5
) -> tuple[SchedWatch, float, float]:
    """Run the named thread bodies under a SchedWatch of this process; the wall window they ran in."""
    watch = SchedWatch({"me": os.getpid()}, 0.01).start()
    time.sleep(0.05)
    t0 = time.time()
    threads = [_in_thread(name, body) for name, body in bodies]
    time.sleep(seconds)
    t1 = time.time()
    for t in threads:
        t.join(2.0)
    watch.stop()
    return watch, t0 + 0.05, t1 - 0.05  # the threads are named and running inside this


def test_a_reader_asleep_on_its_socket_got_no_frame() -> None:
    a, b = socket.socketpair()
    a.settimeout(0.5)

    def wait_for_bytes() -> None:
        with contextlib.suppress(TimeoutError):
            a.recv(1)

    watch, t0, t1 = _watched(("rd", wait_for_bytes))
    a.close()
    b.close()
    assert watch.frame_reader_idle(t0, t1, READER, frame_ms=4.0)


def test_a_reader_at_work_or_a_thread_that_can_hold_the_gil_is_not_idle() -> None:
    watch, t0, t1 = _watched(("rd", _spin(0.5)))
    ran, _ = watch.between(t0, t1)[READER]
    assert ran > 100.0, watch.between(t0, t1)
    assert not watch.frame_reader_idle(t0, t1, READER, frame_ms=4.0)
    # the reader sleeps, but another thread of its process ran most of the window: it may have been kept
    # off the GIL, so this is no evidence that no bytes came
    watch, t0, t1 = _watched(("rd", lambda: time.sleep(0.5)), ("hog", _spin(0.5)))
    assert not watch.frame_reader_idle(t0, t1, READER, frame_ms=4.0)
    # no samples inside the window: no evidence either
    assert not watch.frame_reader_idle(t1 + 10.0, t1 + 11.0, READER, frame_ms=4.0)


def test_watchdog_causes_excuses_only_what_could_not_have_come(tmp_path: Path) -> None:
    log = tmp_path / "sent.jsonl"
    at = 1000.0
    frames = ((1, at - 0.35), (2, at - 0.2))
    log.write_text("".join(json.dumps({"frame": n, "sent": t}) + "\n" for n, t in frames))
    sent = TruthLog(log, "sent")
    newer = "target data 0.30 s old: zero velocity (...)"  # frame 2 left the encoder in time
    none_newer = "target data 0.10 s old: zero velocity (...)"  # the window (T-0.1, T-0.1] is empty
    hold = "watchdog: something without an age"
    camera, gcs = watchdog_causes([(at, newer), (at, none_newer), (at, hold)], sent)
    assert (camera, gcs) == ([none_newer], [newer, hold])
    windows: list[tuple[float, float]] = []
    camera, gcs = watchdog_causes([(at, newer)], sent, lambda t0, t1: windows.append((t0, t1)) or True)
    assert (camera, gcs) == ([newer], [])
    assert windows == [(at - 0.30, at - 0.1)]
