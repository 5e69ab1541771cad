"""Long garbage collections, said in the log: while Python's cyclic collector runs, it holds the interpreter
lock, so every thread of the GCS (frame reader, tracker, setpoint stream) waits for it.

`install()` registers a `gc.callbacks` hook that times each collection; one that lasts at least
`warn_ms` is logged at WARNING (at most one line per `every_s`, with how many such pauses were not logged
since), so a slow output of the vision loop or an offboard watchdog zero can be matched with it.

`freeze_startup()` moves every object alive at that moment (modules, classes, the app's long-lived parts:
some 10^5 in the GCS) out of the collector's sight (`gc.freeze`): a full collection then walks only what
was made since, where it walked them all (gen-2 collections that held every thread 107-144 ms on a busy
2-core machine, docs/benchmarks.md).
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from typing import Any

log = logging.getLogger(__name__)

WARN_MS = 50.0
"""A collection this long (ms) stops the 30 fps fast path for more than a frame and a half."""


class _Watch:
    def __init__(self, warn_ms: float, every_s: float) -> None:
        self.warn_ms, self.every_s = float(warn_ms), float(every_s)
        self._t0: float | None = None
        self._logged = -float("inf")
        self._unsaid = 0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        """gc.callbacks hook: phase "start" or "stop"; info holds the generation and the objects freed."""
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        if self._t0 is None:
            return
        ms, self._t0 = (time.perf_counter() - self._t0) * 1e3, None
        if ms < self.warn_ms:
            return
        now = time.monotonic()
        if now - self._logged < self.every_s:
            self._unsaid += 1
            return
        more = (
            f"; {self._unsaid} more of at least {self.warn_ms:.0f} ms since the last line"
            if self._unsaid
            else ""
        )
        log.warning(
            "garbage collection of generation %s held every thread for %.0f ms (%s objects collected)%s",
            info.get("generation"), ms, info.get("collected"), more,
        )  # fmt: skip
        self._logged, self._unsaid = now, 0


_lock = threading.Lock()
_installed: _Watch | None = None


def install(warn_ms: float = WARN_MS, every_s: float = 1.0) -> None:
    """Start timing collections (once per process; a second call changes nothing)."""
    global _installed
    with _lock:
        if _installed is None:
            _installed = _Watch(warn_ms, every_s)
            gc.callbacks.append(_installed)


def freeze_startup() -> int:
    """Collect once, then freeze every surviving object (see the module docstring); how many were frozen."""
    gc.collect()
    gc.freeze()
    frozen = gc.get_freeze_count()
    log.debug("froze %d start-up objects out of the garbage collector's passes", frozen)
    return frozen


def uninstall() -> None:
    """Stop timing collections."""
    global _installed
    with _lock:
        if _installed is not None and _installed in gc.callbacks:
            gc.callbacks.remove(_installed)
        _installed = None
