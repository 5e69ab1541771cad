"""Benchmark: our exact DTW vs fastdtw (the paper's library) and dtaidistance, on 2-D trajectories.

Prints a markdown table per size: median wall time, speed ratio (their time / ours with path), the DTW
distance each returns and its relative error vs our exact value. Run:
``.venv/bin/python benchmarks/bench_dtw.py [--sizes 1000 3000] [--repeats 3]``.

Notes printed with the table:
- fastdtw is approximate (coarse-to-fine with a radius), and pure Python. Its default ``dist`` is the
  L1 norm for d > 1 (``abs(x - y)`` for 1-D), not the Euclidean distance the paper's metric implies, so we
  time it with ``dist=scipy.spatial.distance.euclidean`` (the paper's call) and show its default's value too.
- dtaidistance defaults to ``inner_dist="squared euclidean"`` and returns sqrt(sum of squared costs), a
  different quantity; we pass ``inner_dist="euclidean"``, which is exactly our metric.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from server.evaluation.dtw import dtw, dtw_distance

_SLOW_S = 10.0  # a method slower than this per run is run once
_PYTHON_DTAI_MAX = 1000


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
    """(median seconds, runs, value) of ``fn``; a run over _SLOW_S seconds ends the repeats."""
    times, value = [], float("nan")
    for _ in range(repeats):
        t0 = time.perf_counter()
        value = float(fn())
        times.append(time.perf_counter() - t0)
        if times[-1] > _SLOW_S:
            break
    return statistics.median(times), len(times), value


def methods(a: np.ndarray, b: np.ndarray) -> list[tuple[str, Callable[[], float]]]:
    """Named callables returning a DTW distance; third-party ones only if importable.

    dtaidistance's pure-Python version (minutes at 3000x3000) only runs up to _PYTHON_DTAI_MAX samples.
    """
    out: list[tuple[str, Callable[[], float]]] = [
        ("ours: dtw (with path)", lambda: dtw(a, b).distance),
        ("ours: dtw_distance (no path)", lambda: dtw_distance(a, b)),
    ]
    try:
        from fastdtw import fastdtw
        from scipy.spatial.distance import euclidean

        out.append(("fastdtw radius=1 dist=euclidean", lambda: fastdtw(a, b, radius=1, dist=euclidean)[0]))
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
            out.append(
                (
                    "dtaidistance dtw_ndim.distance_fast (C)",
                    lambda: dtw_ndim.distance_fast(a, b, inner_dist="euclidean"),
                )
            )
        else:
            print("dtaidistance C library not available: distance_fast skipped")
    except ImportError:
        print("dtaidistance not installed: skipped")
    return out


def bench_size(n: int, repeats: int) -> None:
    """Print one markdown table for n x n 2-D trajectories."""
    a, b = trajectories(n)
    results = [(name, *timed(fn, repeats)) for name, fn in methods(a, b)]
    ours_s, _, exact = results[0][1:]
    print(f"\n### DTW {n}x{n}, 2-D (exact distance {exact:.4f} m)\n")
    print("| method | median s | runs | time / ours (path) | distance | rel. error vs exact |")
    print("|---|---|---|---|---|---|")
    for name, sec, runs, value in results:
        err = (value - exact) / exact
        print(f"| {name} | {sec:.4f} | {runs} | {sec / ours_s:.2f}x | {value:.4f} | {err:+.2e} |")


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
    for n in args.sizes:
        bench_size(n, args.repeats)
    fastdtw_errors(min(args.sizes))
    print(
        "\nfastdtw is approximate (error column) and its default dist is L1 for d > 1; "
        "dtaidistance runs with inner_dist='euclidean' (its default, squared Euclidean, is another metric). "
        f"Methods slower than {_SLOW_S:.0f} s per run are run once; dtaidistance's Python version only up to "
        f"{_PYTHON_DTAI_MAX} samples."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
