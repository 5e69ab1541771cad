"""Soak: `tar-gcs serve` following a `tar-sim` target for a long while, watched from outside.

    python benchmarks/bench_soak.py [--minutes 30] [--video-clients 50] [--sample-s 60]

Both run as real processes on the real models (benchmarks/bench_gcs.py's set-up: arm, take off, box on
the truth box, engage). While it follows, `--video-clients` threads read /ws/video (the GCS takes
`server.max_video_clients` of them and refuses the rest with 1013: the table says how many it took), one
thread reads /ws/state, and another times GET /api/status every 200 ms. Every `--sample-s` it prints a
row: the server's RSS, CPU (% of one core over the interval), threads and open file descriptors, the
/api/status p95 over the interval, the live DTW and whether the follow is still engaged (a follow that a
tracking loss ended is engaged again once the target is tracked; the count is in the summary). The summary
gives the RSS growth from the end of the warm-up (the first sample) to the end.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_gcs import SLOW_TARGET, TOKEN, Bench

from tests.sim_process import GcsProcess, SimProcess


class Watchers:
    """The clients: video readers, a state reader and an /api/status timer, until `stop` is set."""

    def __init__(self, gcs: GcsProcess, video_clients: int) -> None:
        self.gcs, self.stop = gcs, threading.Event()
        self.status_ms: list[tuple[float, float]] = []
        self.video_open = self.video_refused = 0
        self._lock = threading.Lock()
        self.threads = [threading.Thread(target=self._video, daemon=True) for _ in range(video_clients)]
        self.threads += [threading.Thread(target=self._state, daemon=True)]
        self.threads += [threading.Thread(target=self._status, daemon=True)]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def _video(self) -> None:
        try:
            with connect(
                self.gcs.ws_url + "/ws/video", subprotocols=self.gcs.ws_protocols, max_size=2**24
            ) as ws:
                with self._lock:
                    self.video_open += 1
                while not self.stop.is_set():
                    ws.recv(timeout=10)
        except ConnectionClosed as exc:
            if exc.rcvd is not None and exc.rcvd.code == 1013:  # over server.max_video_clients
                with self._lock:
                    self.video_refused += 1
        except (InvalidStatus, OSError, TimeoutError):
            pass

    def _state(self) -> None:
        try:
            with connect(self.gcs.ws_url + "/ws/state", subprotocols=self.gcs.ws_protocols) as ws:
                while not self.stop.is_set():
                    ws.recv(timeout=10)
        except (ConnectionClosed, InvalidStatus, OSError, TimeoutError):
            pass  # the server went away at the end

    def _status(self) -> None:
        with httpx.Client(base_url=self.gcs.url, timeout=10.0) as c:
            while not self.stop.is_set():
                t0 = time.perf_counter()
                c.get("/api/status")
                self.status_ms.append((time.monotonic(), (time.perf_counter() - t0) * 1e3))
                time.sleep(0.2)


def sample(proc: psutil.Process, w: Watchers, since: float, s: dict[str, Any]) -> dict[str, Any]:
    lat = [ms for t, ms in w.status_ms if t >= since]
    dtw = (s.get("dtw") or {}).get("mean_m")
    return {
        "rss_mb": proc.memory_info().rss / 2**20,
        "cpu": proc.cpu_percent(),
        "threads": proc.num_threads(),
        "fds": proc.num_fds(),
        "p95": float(np.percentile(lat, 95)) if lat else float("nan"),
        "dtw": dtw,
        "engaged": s["offboard"]["engaged"],
    }


def keep_following(b: Bench) -> bool:
    """Engage again when a loss ended the follow and the target is tracked again; True when it did."""
    s = b.status()
    if s["offboard"]["engaged"] or s["track"]["state"] != "tracking":
        return False
    return b.http.post("/api/flight/engage").status_code == 200


def soak(b: Bench, sim: SimProcess, gcs: GcsProcess, args: argparse.Namespace) -> None:
    proc = psutil.Process(gcs.proc.pid)  # type: ignore[union-attr]
    w = Watchers(gcs, args.video_clients)
    w.start()
    proc.cpu_percent()
    print("| min | RSS MB | CPU % | threads | fds | /api/status p95 ms | live DTW m | engaged |")
    print("|---|---|---|---|---|---|---|---|")
    t0 = last = time.monotonic()
    rows, reengaged = [], 0
    try:
        while time.monotonic() - t0 < args.minutes * 60.0:
            time.sleep(1.0)
            if not sim.running:  # a soak without a vehicle and a camera measures nothing
                print(f"tar-sim died after {(time.monotonic() - t0) / 60:.1f} min: {sim.stderr_tail()}")
                break
            reengaged += keep_following(b)
            if time.monotonic() - last >= args.sample_s:
                row = sample(proc, w, last, b.status())
                last = time.monotonic()
                rows.append(row)
                print(_row(last - t0, row), flush=True)
    finally:
        w.stop.set()
    if len(rows) >= 2:
        growth = (rows[-1]["rss_mb"] - rows[0]["rss_mb"]) / rows[0]["rss_mb"] * 100.0
        p95 = np.percentile([ms for _, ms in w.status_ms], 95)
        taken = w.video_open - w.video_refused
        print(
            f"\nRSS growth after the first sample: {growth:+.1f} %; video clients taken {taken}, "
            f"refused {w.video_refused}; re-engaged {reengaged} times; /api/status p95 {p95:.0f} ms"
        )


def _row(elapsed_s: float, r: dict[str, Any]) -> str:
    dtw = "-" if r["dtw"] is None else f"{r['dtw']:.2f}"
    return (f"| {elapsed_s / 60:.1f} | {r['rss_mb']:.0f} | {r['cpu']:.0f} | {r['threads']} | {r['fds']} | "
            f"{r['p95']:.0f} | {dtw} | {r['engaged']} |")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--video-clients", type=int, default=50)
    ap.add_argument("--sample-s", type=float, default=60.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp, SimProcess(overrides=SLOW_TARGET) as sim:
        cfg = sim.gcs_config(Path(tmp), flight={"hold_after_s": 8.0})
        with GcsProcess(cfg, TOKEN) as gcs:
            b = Bench(gcs)
            b.prepare()
            b.act("engage")
            soak(b, sim, gcs, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
