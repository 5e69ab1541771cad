"""The fast path's frame rate and the model jobs' latency, with the models busy, with and without a CPU hog.

A live 30 fps camera is simulated over rendered simulator frames (tests.pipeline.sim_scenes, apriltag_sine
as a following drone sees it): frame i becomes available at i / 30 s and the loop always takes the newest
one (older ones are dropped, as a live reader keeps only the latest frame). A TrackSession with the real
models tracks the tag from a box query, with checks back to back (tau 1 frame: the worker is never idle, the
worst case of the slow path). Measured per condition: the fast path's processed frames per second, its
update() time (median, p95), its longest gap between two processed frames and how many gaps exceeded
STALL_MS (the offboard watchdog stops a follow on target data older than 0.3 s), frames tracked, and the
worker's job time (median, p95, from Result.worker_ms).

Conditions, each in the same run, alone and beside one busy-loop process per core at the GCS's own
priority (an operator's laptop that also runs other things): `--vary threads` (default) onnxruntime's
intra-op threads at one per core and at the cores less one (models.threads unset); `--vary nice` the
worker and onnxruntime's threads at nice 0 and at `--nice N`; `--vary process` the models on the session's
worker thread against in their own process (models.process, server/pipeline/model_process.py).
With `--realtime P` the fast path's thread runs SCHED_RR at P, as the GCS's vision loop does where the OS
permits it (server.fast_path_realtime); the model threads stay normal, the busy loops too.

Prints a markdown table.
Usage: python benchmarks/bench_load.py [--seconds S] [--vary threads|nice|process] [--nice N] [--realtime P]
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing as mp
import os
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.factory import build_track_session
from server.pipeline.priority import lower_this_thread, make_this_thread_realtime
from server.pipeline.runtime import model_threads
from server.pipeline.types import Frame, TrackStatus
from server.settings import load_settings
from tests.pipeline.sim_scenes import sim_sequence

FPS = 30.0
STALL_MS = 100.0  # a gap between two processed frames longer than this counts as a stall (3 frames)


def _hog(stop: mp.Event) -> None:  # type: ignore[valid-type]
    lower_this_thread(0)  # a busy loop of another program: never the real-time policy it may inherit
    while not stop.is_set():  # type: ignore[attr-defined]
        sum(i * i for i in range(10_000))


@contextlib.contextmanager
def _normal_after() -> Iterator[None]:
    """The calling thread back to SCHED_OTHER on exit (the next condition loads its models normal)."""
    try:
        yield
    finally:
        lower_this_thread(0)


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100.0 * (len(s) - 1)))] if s else float("nan")


def run_condition(
    frames: list,
    nice: int,
    seconds: float,
    threads: int | None = None,
    realtime: int = 0,
    process: bool = False,
) -> dict[str, float]:
    """One live run of `seconds`: the session at worker/model niceness `nice`, `threads` per model, the
    models in their own process or not, its fast path (this thread) at SCHED_RR `realtime` (0: normal) once
    the models are loaded (onnxruntime's threads inherit the policy of the thread that creates a session:
    the GCS loads them on a normal one)."""
    models = {"nice": nice, "threads": threads, "process": process}
    settings = load_settings(None, vision={"tau_frames": 1}, models=models)
    session = build_track_session(settings)
    images = [img for img, _ in frames]
    first_box = next(b for _, b in frames if b is not None)
    update_ms, worker_ms, gaps_ms, tracked, processed = [], [], [], 0, 0
    with session, _normal_after():
        if realtime and not make_this_thread_realtime(realtime, "bench_load's fast path"):
            raise SystemExit(f"cannot run the fast path at SCHED_RR {realtime} here (see the warning)")
        start = time.perf_counter()
        session.set_queries([first_box])
        last, t_prev = -1, None
        while (now := time.perf_counter() - start) < seconds:
            i = int(now * FPS)
            if i == last:
                time.sleep(max(0.0, (i + 1) / FPS - now))
                continue
            last = i
            frame = Frame(images[i % len(images)], i, i / FPS)
            t0 = time.perf_counter()
            state = session.update(frame)
            t1 = time.perf_counter()
            update_ms.append((t1 - t0) * 1e3)
            if t_prev is not None:
                gaps_ms.append((t1 - t_prev) * 1e3)
            t_prev = t1
            processed += 1
            tracked += state.state == TrackStatus.TRACKING
            w = state.latency_ms.get("worker", 0.0)
            if w and (not worker_ms or w != worker_ms[-1]):
                worker_ms.append(w)
        elapsed = time.perf_counter() - start
    return {
        "fps": processed / elapsed,
        "update_p50": statistics.median(update_ms),
        "update_p95": _pct(update_ms, 95),
        "gap_max": max(gaps_ms, default=float("nan")),
        "stalls": float(sum(g > STALL_MS for g in gaps_ms)),
        "tracked": tracked / max(1, processed),
        "worker_p50": statistics.median(worker_ms) if worker_ms else float("nan"),
        "worker_p95": _pct(worker_ms, 95),
        "jobs": float(len(worker_ms)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=12.0, help="seconds per condition")
    ap.add_argument(
        "--vary", choices=("threads", "nice", "process"), default="threads", help="what the rows compare"
    )
    ap.add_argument("--nice", type=int, default=5, help="--vary nice: the lowered niceness")
    ap.add_argument("--realtime", type=int, default=0, help="SCHED_RR priority of the fast path (0: normal)")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    # (label, nice, threads, process) per condition: the old setting first, then the one to compare
    base = load_settings(None).models.nice
    if args.vary == "threads":
        default = model_threads(None)
        variants = [
            (f"{n} ({what}{', default' if n == default else ''})", base, n, False)
            for n, what in ((cores, "one per core"), (max(1, cores - 1), "the cores less one"))
        ]
    elif args.vary == "process":
        variants = [("worker thread", base, None, False), ("own process", base, None, True)]
    else:
        variants = [("nice 0", 0, None, False), (f"nice {args.nice}", args.nice, None, False)]
    frames = list(sim_sequence("apriltag_sine", int(FPS * 8)))
    rows = []
    for hog in (False, True):
        stop = mp.Event()
        hogs = (
            [mp.Process(target=_hog, args=(stop,), daemon=True) for _ in range(os.cpu_count() or 1)]
            if hog
            else []
        )
        for p in hogs:
            p.start()
        try:
            for label, n, threads, process in variants:
                r = run_condition(frames, n, args.seconds, threads, args.realtime, process)
                rows.append((hog, label, r))
        finally:
            stop.set()
            for p in hogs:
                p.join(5.0)
    rt = f"fast path SCHED_RR {args.realtime}" if args.realtime else "fast path normal priority"
    print(f"bench_load: {args.seconds:.0f} s per condition, 30 fps live source, checks back to back, "
          f"{os.cpu_count()} cores, {rt}")  # fmt: skip
    print()
    head = f"| busy loops | model {args.vary} | fast path fps | update p50 / p95 ms | longest gap ms"
    print(head + f" | gaps > {STALL_MS:.0f} ms | tracked | job p50 / p95 ms | jobs |")
    print("|---|---|---|---|---|---|---|---|---|")
    for hog, label, r in rows:
        print(
            f"| {'1 per core' if hog else 'none'} | {label} | {r['fps']:.1f} | {r['update_p50']:.1f} / "
            f"{r['update_p95']:.1f} | {r['gap_max']:.0f} | {r['stalls']:.0f} | {r['tracked']:.2f} | "
            f"{r['worker_p50']:.0f} / {r['worker_p95']:.0f} | {r['jobs']:.0f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
