"""How the e2e test tells the camera's watchdog events from the GCS's: SchedWatch on real threads of a
child process (real /proc schedstat), and watchdog_causes on a real frames log."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from tests.web.e2e_helpers import TruthLog, watchdog_causes
from tests.web.sched_watch import SchedWatch

ROOT = Path(__file__).resolve().parents[2]
READER = "child:rd"

# A process of its own, as the GCS is to the e2e test (a watch in the same process would compete with the
# watched threads for its GIL): threads named by argv ("rd:recv", "rd:spin", "rd:sleep", "hog:hold"), each
# running its body for 0.5 s once a line comes on stdin. hold: sum(range(2e6)) is one C call that keeps the
# GIL ~10-40 ms a time (as a long collection or a big copy would); spin gives it up every few microseconds.
CHILD = """
import socket, sys, threading, time
from server.pipeline.priority import name_this_thread
a, b = socket.socketpair()
a.settimeout(0.5)
def _recv():
    try:
        a.recv(1)
    except TimeoutError:
        pass
def _busy(chunk):
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        sum(range(chunk))
bodies = {
    "recv": _recv,
    "spin": lambda: _busy(1000),
    "hold": lambda: _busy(2_000_000),
    "sleep": lambda: time.sleep(0.5),
}
go, named = threading.Event(), []
def run(name, body):
    name_this_thread(name)
    named.append(name)
    go.wait()
    bodies[body]()
threads = [threading.Thread(target=run, args=arg.split(":")) for arg in sys.argv[1:]]
for t in threads:
    t.start()
while len(named) < len(threads):
    time.sleep(0.01)
print("named", flush=True)
sys.stdin.readline()
go.set()
for t in threads:
    t.join()
"""


def _watched(*threads: str) -> tuple[SchedWatch, float, float]:
    """Run CHILD with these threads under a SchedWatch; the wall window their bodies ran in."""
    proc = subprocess.Popen([sys.executable, "-c", CHILD, *threads], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)  # fmt: skip
    try:
        assert proc.stdout is not None
        assert proc.stdin is not None
        assert proc.stdout.readline().strip() == "named"  # the watch labels a thread by its first name
        watch = SchedWatch({"child": proc.pid}, 0.01).start()
        time.sleep(0.05)
        t0 = time.time()
        proc.stdin.write("go\n")
        proc.stdin.flush()
        time.sleep(0.5)
        t1 = time.time()
        proc.wait(10.0)
        watch.stop()
    finally:
        proc.kill()
    return watch, t0 + 0.05, t1 - 0.05  # the bodies run inside this


def test_a_reader_asleep_on_its_socket_got_no_frame() -> None:
    watch, t0, t1 = _watched("rd:recv")
    assert READER in watch.between(t0, t1)  # the reader was seen, asleep
    assert watch.frame_reader_idle(t0, t1, READER, frame_ms=4.0)


def test_a_reader_at_work_or_a_thread_that_can_hold_the_gil_is_not_idle() -> None:
    watch, t0, t1 = _watched("rd:spin")
    ran, waited = watch.between(t0, t1)[READER]
    assert ran + waited > 100.0, watch.between(t0, t1)
    assert not watch.frame_reader_idle(t0, t1, READER, frame_ms=4.0)
    # the reader sleeps, but another thread of its process held the GIL most of the window (running or
    # queued for a core meanwhile): the reader may have been kept from its bytes, so this is no evidence
    watch, t0, t1 = _watched("rd:sleep", "hog:hold")
    ran, waited = watch.between(t0, t1)["child:hog"]
    assert ran + waited > 0.5 * (t1 - t0) * 1e3, watch.between(t0, t1)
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
