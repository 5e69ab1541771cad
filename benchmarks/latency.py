"""What the latency benchmarks share: a sender of counter-coded frames that notes when each went out, and
the median / p95 cells of a latency table (bench_rtsp_latency.py, bench_browser.py).

The counter is the bar code of `sim.pattern.pattern_frame`, read back by `sim.pattern.read_counter` (or the
page's paint hook); latency = when a frame was received or painted - when its counter was pushed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from sim.pattern import COUNTER_BITS, pattern_frame
from sim.rtsp import RtspServer


class CounterSender:
    """Pushes counter frames into `server` at its fps; `sent[counter]` = `clock()` when it was pushed.

    Args:
        server: a started RtspServer.
        clock: the clock the reader compares with (time.monotonic in one process, s; the page's
            Date.now, wall ms, for a browser).
    """

    def __init__(self, server: RtspServer, clock: Callable[[], float] = time.monotonic) -> None:
        self.server = server
        self.clock = clock
        self.sent: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="counter-sender", daemon=True)

    def _run(self) -> None:
        period, start, i = 1.0 / self.server.fps, time.monotonic(), 0
        while not self._stop.is_set():
            image = pattern_frame(i, self.server.width, self.server.height)
            self.sent[i % (1 << COUNTER_BITS)] = self.clock()
            self.server.push(image)
            i += 1
            self._stop.wait(max(0.0, start + i * period - time.monotonic()))

    def __enter__(self) -> CounterSender:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)


def median_p95(latencies_ms: Sequence[float]) -> str:
    """The "median | p95" cells (ms, one decimal) of a markdown row; nan for no samples."""
    lat = np.array(latencies_ms, float) if len(latencies_ms) else np.array([np.nan])
    return f"{np.median(lat):.1f} | {np.percentile(lat, 95):.1f}"
