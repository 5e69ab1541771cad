"""Which threads waited for a core, and when: Linux schedstat of named processes' threads, sampled.

/proc/PID/task/TID/schedstat holds a thread's time on a CPU and its time runnable but waiting for one (ns,
cumulative). Sampled every `interval_s`, the difference over a window says, per thread, how long it ran
and how long it queued: a tracker that needed 15 ms and queued 300 ms in the window of a late setpoint was
starved; a frame reader that neither ran nor queued had nothing to read (the camera sent nothing).

Threads are labelled "<process label>:<comm>" (the GCS names its fast-path threads: vision, rtsp-source,
flight; the main thread is "<label>:main", e.g. tar-sim's render loop).
"""

from __future__ import annotations

import threading
import time
from bisect import bisect_right
from collections import defaultdict
from pathlib import Path


class SchedWatch:
    """Sample the threads of {label: pid} every interval_s on a thread of its own until stop()."""

    def __init__(self, pids: dict[str, int], interval_s: float = 0.02) -> None:
        self.pids, self.interval_s = pids, interval_s
        # (pid, tid) -> label, and its samples: wall time s, cumulative run ns, cumulative wait ns
        self.labels: dict[tuple[int, int], str] = {}
        self.samples: dict[tuple[int, int], list[tuple[float, int, int]]] = defaultdict(list)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sched-watch", daemon=True)

    def start(self) -> SchedWatch:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.time()
            for label, pid in self.pids.items():
                try:
                    tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
                except OSError:
                    continue  # the process ended
                for tid in tids:
                    row = self._read(label, pid, tid)
                    if row is not None:
                        self.samples[(pid, tid)].append((now, *row))
            self._stop.wait(self.interval_s)

    def _read(self, label: str, pid: int, tid: int) -> tuple[int, int] | None:
        """(run ns, wait ns) of one thread, its label refreshed now and then (names are set at start)."""
        task, key = Path(f"/proc/{pid}/task/{tid}"), (pid, tid)
        try:
            run_ns, wait_ns = (int(v) for v in (task / "schedstat").read_text().split()[:2])
            if key not in self.labels or len(self.samples[key]) % 50 == 0:
                comm = "main" if tid == pid else (task / "comm").read_text().strip()
                self.labels[key] = f"{label}:{comm}"
        except OSError:
            return None  # the thread ended
        return run_ns, wait_ns

    def between(self, t0: float, t1: float) -> dict[str, tuple[float, float]]:
        """Per label: (ms on a CPU, ms waiting for one) within wall times [t0, t1] (threads of one label
        summed), from the samples nearest inside the window."""
        out: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
        for key, rows in self.samples.items():
            times = [r[0] for r in rows]
            i, j = bisect_right(times, t0), bisect_right(times, t1) - 1
            if i >= len(rows) or j <= i:
                continue
            acc = out[self.labels[key]]
            acc[0] += (rows[j][1] - rows[i][1]) / 1e6
            acc[1] += (rows[j][2] - rows[i][2]) / 1e6
        return {k: (v[0], v[1]) for k, v in out.items()}

    def frame_reader_idle(self, t0: float, t1: float, reader: str, frame_ms: float) -> bool:
        """True when, within wall times [t0, t1], `reader` (a label, e.g. "gcs:rtsp-source") did no frame's
        work and nothing of its process kept it from one: the reader's threads ran and queued for less than
        a quarter of `frame_ms` (its mean CPU per frame, ms), so they slept on their socket (no bytes came),
        and no other thread of the process ran or queued for half the window (long enough to keep the
        reader off the GIL). False without the reader's samples inside the window (no evidence). The
        edges are the nearest samples inside: up to one interval_s of each end goes unseen."""
        use = self.between(t0, t1)
        if reader not in use:
            return False
        ran, waited = use[reader]
        if ran + waited >= frame_ms / 4.0:
            return False
        process, half_ms = reader.split(":")[0] + ":", (t1 - t0) * 1e3 / 2.0
        others = [r + w for k, (r, w) in use.items() if k.startswith(process) and k != reader]
        return all(busy < half_ms for busy in others)

    def table(self, windows: list[tuple[float, float, str]], top: int = 6) -> str:
        """A Markdown table: one row per (t0, t1, what) window, its `top` threads by waiting time."""
        lines = ["| window | what | threads: waited / ran ms (most waiting first) |", "|---|---|---|"]
        for t0, t1, what in windows:
            got = sorted(self.between(t0, t1).items(), key=lambda kv: -kv[1][1])[:top]
            cells = ", ".join(f"{k} {w:.0f}/{r:.0f}" for k, (r, w) in got)
            at = time.strftime("%H:%M:%S", time.gmtime(t0))
            lines.append(f"| {at} +{t1 - t0:.2f} s | {what} | {cells} |")
        return "\n".join(lines)
