"""Long flights: the live DTW's cost per update and the truth buffer's memory over 60 simulated minutes.

    python benchmarks/bench_long_flight.py [--minutes 60] [--hz 30] [--repeats 3]

Feeds a RunTracker (server/mission_state.py) the truth records of a follow at `--hz` (tar-sim's camera and
truth rate), as the mission does, writing the run record to a temporary folder. At each checkpoint it times
one live update (the exact DTW of the last LIVE_WINDOW_S, what the GCS computes every 2 s; median CPU
time of `--repeats`) beside what the GCS did before (the exact DTW of the whole run so far, numpy backend,
every 2 s), and reports the buffer's rows and bytes beside what the old list of tuples held (tracemalloc).
At the end it times the whole-run exact score the run's summary gets (numpy, on a worker thread in the GCS).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server.evaluation.records import RunRecorder
from server.evaluation.score import follow_dtw
from server.mission_state import LIVE_WINDOW_S, RunTracker

CHECKPOINTS_MIN = (1, 5, 10, 20, 30, 45, 60)


def dtw_numpy(*args: np.ndarray) -> dict[str, float] | None:
    return follow_dtw(*args, backend="numpy")


def truth_record(t: float, rng: np.random.Generator) -> dict:
    """A target on a slow figure-eight, a drone 1.5 s behind it with 0.2 m of noise (NED metres)."""
    tn, te = 8.0 * math.sin(t / 25.0), 5.0 * math.sin(t / 12.5)
    lag = t - 1.5
    dn, de = 8.0 * math.sin(lag / 25.0) + rng.normal(0, 0.2), 5.0 * math.sin(lag / 12.5) + rng.normal(0, 0.2)
    return {"stamp": t, "drone": {"n": dn, "e": de, "d": -6.0}, "target": {"n": tn, "e": te, "d": 0.0}}


def old_list_bytes(n: int) -> int:
    """What the old `_truth` list of 7-float tuples held for n samples (tracemalloc)."""
    tracemalloc.start()
    rows = [tuple(float(i + k) for k in range(7)) for i in range(n)]
    size = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    del rows
    return size


def timed(fn, repeats: int) -> float:
    """Median CPU seconds of fn() (process time: on a shared machine wall time mostly measures the others)."""
    runs = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        runs.append(time.process_time() - t0)
    return statistics.median(runs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    marks = [m for m in CHECKPOINTS_MIN if m <= args.minutes] or [args.minutes]
    with tempfile.TemporaryDirectory() as tmp:
        tracker = RunTracker()
        tracker.open(RunRecorder(Path(tmp) / "run", {"bench": "long_flight"}))
        print(f"live window {LIVE_WINDOW_S:.0f} s; truth at {args.hz:g} Hz; medians of {args.repeats}")
        print(
            "| flight min | truth samples | buffer rows | buffer MB | old list MB | live update ms CPU "
            "| old whole-run update ms CPU |"
        )
        print("|---|---|---|---|---|---|---|")
        i, t0 = 0, 1_000_000.0
        for mark in marks:
            while i < mark * 60.0 * args.hz:
                tracker.record_truth(truth_record(t0 + i / args.hz, rng))
                i += 1
            live = timed(lambda: tracker.live_dtw(dtw_numpy), args.repeats)
            whole = tracker._truth.all()  # what the old code scored every 2 s
            old = timed(lambda w=whole: dtw_numpy(w[:, 0], w[:, 1:4], w[:, 4:7]), 1)
            buf = tracker._truth
            print(f"| {mark:g} | {i} | {len(buf)} | {len(buf) * 7 * 8 / 2**20:.1f} | "
                  f"{old_list_bytes(i) / 2**20:.1f} | {live * 1e3:.0f} | {old * 1e3:.0f} |")  # fmt: skip
        finish = tracker.detach("bench")
        t = time.process_time()
        summary = finish(dtw_numpy)
        print(f"\nwhole-run exact score at the end: {time.process_time() - t:.2f} s CPU "
              f"(mean DTW {summary['mean_dtw_m']:.3f} m; numpy, off the flight loop)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
