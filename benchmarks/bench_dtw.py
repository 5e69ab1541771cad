"""Benchmark: our exact DTW (numba and numpy backends) vs fastdtw (the paper's library) and dtaidistance.

Prints the numba JIT compile time (cold, in a subprocess with an empty cache dir) and the first call's
time in this process (a load from numba's disk cache once compiled), then a markdown table per size of
2-D trajectories: median wall time after a warm-up, speed ratios (fastdtw radius=1's time / this method's,
dtaidistance C's time / this method's), the DTW distance each returns and its relative error vs our exact
value. Run: ``.venv/bin/python benchmarks/bench_dtw.py [--sizes 1000 3000] [--repeats 3]``.

Notes printed with the table:
- fastdtw is approximate (coarse-to-fine with a radius), and pure Python. Its default ``dist`` is the
  L1 norm for d > 1 (``abs(x - y)`` for 1-D), not the Euclidean distance the paper's metric implies, so we
  time it with ``dist=scipy.spatial.distance.euclidean`` (the paper's call) and show its default's value too.
- dtaidistance defaults to ``inner_dist="squared euclidean"`` and returns sqrt(sum of squared costs), a
  different quantity; we pass ``inner_dist="euclidean"``, which is exactly our metric.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from server.evaluation.dtw import available_backends, dtw, dtw_distance, warm_up

_SLOW_S = 10.0  # a method slower than this per run is run once
_MIN_TOTAL_S = 0.5  # fast methods repeat until they have run this long (at most _MAX_RUNS runs)
_MAX_RUNS = 50
_PYTHON_DTAI_MAX = 1000
_FASTDTW = "fastdtw radius=1 dist=euclidean"
_DTAI_C = "dtaidistance dtw_ndim.distance_fast (C)"


def independent_walks(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Two unrelated (n, 2) random walks, metres: where fastdtw's coarse-to-fine search goes wrong."""
    rng = np.random.default_rng(seed)
    return tuple(np.cumsum(rng.normal(0.0, 0.1, size=(2, n, 2)), axis=1))


def follow_with_pause(n: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A target that stops for a third of the run while the drone drifts: two (n, 2) arrays, metres."""
    target, drone = trajectories(n, seed)
    stop = slice(n // 3, 2 * n // 3)
    target[stop] = target[n // 3]
    drone[stop] = target[n // 3] + np.cumsum(np.full((len(target[stop]), 2), 0.01), axis=0)
    return target, drone


def trajectories(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A target random walk and a drone that follows it with lag and noise: two (n, 2) float64, metres."""
    rng = np.random.default_rng(seed)
    target = np.cumsum(rng.normal(0.0, 0.1, size=(n, 2)), axis=0)
    lag = 5
    drone = np.vstack([np.repeat(target[:1], lag, axis=0), target[:-lag]])
    return target, drone + rng.normal(0.0, 0.05, size=(n, 2))


def timed(fn: Callable[[], float], repeats: int) -> tuple[float, int, float]:
    """(median seconds, runs, value) of ``fn`` after one warm-up run (none if that took over _SLOW_S).

    At least ``repeats`` runs, more (up to _MAX_RUNS) until _MIN_TOTAL_S; a run over _SLOW_S ends them.
    """
    t0 = time.perf_counter()
    value = float(fn())
    if time.perf_counter() - t0 > _SLOW_S:
        return time.perf_counter() - t0, 1, value
    times: list[float] = []
    while len(times) < repeats or (sum(times) < _MIN_TOTAL_S and len(times) < _MAX_RUNS):
        t0 = time.perf_counter()
        value = float(fn())
        times.append(time.perf_counter() - t0)
        if times[-1] > _SLOW_S:
            break
    return statistics.median(times), len(times), value


def compile_times() -> None:
    """Print numba's cold compile time (fresh cache dir, subprocess) and this process's first call."""
    if "numba" not in available_backends():
        print("numba not installed: only the numpy backend runs")
        return
    code = "from server.evaluation.dtw import warm_up; print(warm_up('numba'))"
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
    first = warm_up("numba")
    print(
        f"numba JIT compile, cold (empty cache): {float(out.stdout.split()[-1]):.1f} s; first call in this "
        f"process (numba's disk cache): {first:.2f} s. Not in the timings below (they warm up first)."
    )


def methods(a: np.ndarray, b: np.ndarray) -> list[tuple[str, Callable[[], float]]]:
    """Named callables returning a DTW distance; third-party ones only if importable.

    dtaidistance's pure-Python version (minutes at 3000x3000) only runs up to _PYTHON_DTAI_MAX samples.
    """
    out: list[tuple[str, Callable[[], float]]] = []
    for backend in available_backends():
        out.append((f"ours {backend}: dtw (with path)", lambda be=backend: dtw(a, b, backend=be).distance))
        out.append(
            (f"ours {backend}: dtw_distance (no path)", lambda be=backend: dtw_distance(a, b, backend=be))
        )
    try:
        from fastdtw import fastdtw
        from scipy.spatial.distance import euclidean

        out.append((_FASTDTW, lambda: fastdtw(a, b, radius=1, dist=euclidean)[0]))
        out.append(("fastdtw radius=1 default dist (L1!)", lambda: fastdtw(a, b, radius=1)[0]))
    except ImportError:
        print("fastdtw or scipy not installed: skipped")
    try:
        from dtaidistance import dtw as dtai_dtw
        from dtaidistance import dtw_ndim

        if max(len(a), len(b)) <= _PYTHON_DTAI_MAX:
            python_dtai = lambda: dtw_ndim.distance(a, b, inner_dist="euclidean")  # noqa: E731
            out.append(("dtaidistance dtw_ndim.distance (Python)", python_dtai))
        if dtai_dtw.try_import_c():
            out.append((_DTAI_C, lambda: dtw_ndim.distance_fast(a, b, inner_dist="euclidean")))
        else:
            print("dtaidistance C library not available: distance_fast skipped")
    except ImportError:
        print("dtaidistance not installed: skipped")
    return out


def bench_size(n: int, repeats: int) -> None:
    """Print one markdown table for n x n 2-D trajectories."""
    a, b = trajectories(n)
    results = [(name, *timed(fn, repeats)) for name, fn in methods(a, b)]
    exact = results[0][3]
    ref_s = {name: sec for name, sec, _, _ in results}
    print(f"\n### DTW {n}x{n}, 2-D (exact distance {exact:.4f} m)\n")
    print(
        "| method | median s | runs | fastdtw r=1 s / this | dtaidist. C s / this | distance | rel. error |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, sec, runs, value in results:
        ratios = [f"{ref_s[ref] / sec:.1f}x" if ref in ref_s else "-" for ref in (_FASTDTW, _DTAI_C)]
        err = (value - exact) / exact
        print(f"| {name} | {sec:.4f} | {runs} | {' | '.join(ratios)} | {value:.4f} | {err:+.2e} |")


def fastdtw_errors(n: int) -> None:
    """Print fastdtw's relative error vs our exact DTW on a few kinds of trajectory pairs."""
    try:
        from fastdtw import fastdtw
        from scipy.spatial.distance import euclidean
    except ImportError:
        return
    print(f"\n### fastdtw (dist=euclidean) error vs exact DTW, {n}x{n}, 2-D\n")
    print("| case | exact m | radius=1 | radius=10 |")
    print("|---|---|---|---|")
    for name, make in [
        ("follow", trajectories),
        ("independent walks", independent_walks),
        ("follow with pause", follow_with_pause),
    ]:
        a, b = make(n)
        exact = dtw_distance(a, b)
        errs = [(fastdtw(a, b, radius=r, dist=euclidean)[0] - exact) / exact for r in (1, 10)]
        print(f"| {name} | {exact:.3f} | {errs[0]:+.2e} | {errs[1]:+.2e} |")


def main() -> int:
    """Parse arguments and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    compile_times()
    for n in args.sizes:
        bench_size(n, args.repeats)
    fastdtw_errors(min(args.sizes))
    print(
        "\nfastdtw is approximate (error column) and its default dist is L1 for d > 1; "
        "dtaidistance runs with inner_dist='euclidean' (its default, squared Euclidean, is another metric). "
        f"Each method runs once to warm up, then >= --repeats times (fast ones until {_MIN_TOTAL_S} s); "
        f"methods slower than {_SLOW_S:.0f} s per run are run once; dtaidistance's Python version only up to "
        f"{_PYTHON_DTAI_MAX} samples. Ratios above 1 mean this method is faster."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
