"""Say where a loop thread is stuck: one that finished no iteration for `after_s` while its input kept coming.

A stalled vision loop shows on the page as a frozen picture while the GCS's stream is live (the offboard
watchdog zeroes the velocity meanwhile: no fresh target data); the log then names the line the loop waits
in, once per stall, and how long the stall lasted when it ends.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections.abc import Callable

log = logging.getLogger(__name__)


class StallWatch:
    """A daemon thread checking every `every_s` whether `thread` is overdue.

    Args:
        thread: the watched thread (started by its owner).
        name: what the log calls it.
        waiting: True while the thread has work it has not done (e.g. the camera keeps sending frames);
            a thread idle for want of input is not stalled.
        after_s: no `beat()` for this long (s) while `waiting()` is a stall.
        every_s: the check period, s.
    """

    def __init__(
        self,
        thread: threading.Thread,
        name: str,
        waiting: Callable[[], bool],
        *,
        after_s: float = 3.0,
        every_s: float = 1.0,
    ) -> None:
        self._thread, self.name, self._waiting = thread, name, waiting
        self.after_s, self.every_s = float(after_s), float(every_s)
        self._last = time.monotonic()
        self._stalled_at: float | None = None  # monotonic s of the last beat before a reported stall
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self._run, name=f"{name}-watch", daemon=True)

    def start(self) -> None:
        self._last = time.monotonic()
        self._watcher.start()

    def stop(self) -> None:
        self._stop.set()

    def beat(self) -> None:
        """The watched thread finished an iteration (cheap: called once per frame)."""
        now = time.monotonic()
        stalled, self._stalled_at, self._last = self._stalled_at, None, now
        if stalled is not None:
            log.warning("%s: going again after %.1f s", self.name, now - stalled)

    def stack(self) -> str:
        """The watched thread's innermost frames, one line each (empty when it is not running)."""
        frame = sys._current_frames().get(self._thread.ident or -1)
        if frame is None:
            return ""
        lines = traceback.format_stack(frame)[-6:]
        return " <- ".join(ln.strip().replace("\n", ": ") for ln in reversed(lines))

    def check(self) -> bool:
        """One check (the watcher's body); True when it reported a stall now."""
        last = self._last
        if self._stalled_at is not None or time.monotonic() - last < self.after_s:
            return False
        try:
            if not self._waiting() or self._last != last:  # idle for want of input, or it just went on
                return False
        except Exception:  # the input's own state is unreadable: nothing to say about the thread
            return False
        self._stalled_at = last
        log.warning(
            "%s: nothing done for %.1f s while its input waits; it is in: %s",
            self.name, time.monotonic() - last, self.stack() or "(not running)",
        )  # fmt: skip
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self.check()
