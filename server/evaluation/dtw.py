"""Exact dynamic time warping (DTW) between two trajectories: compiled with numba, or pure numpy.

The paper (TAR, after FAn) scores following by DTW between the drone's and the target's trajectories:
`distance` is the cumulative Euclidean cost along the optimal warping path and `mean_distance` is that cost
divided by the path length (metres when the inputs are metres).

Algorithm: the textbook recurrence ``D[i, j] = c[i, j] + min(D[i-1, j-1], D[i-1, j], D[i, j-1])``,
evaluated one row at a time. A row's diagonal and vertical terms are one vectorised ``minimum``; its
horizontal chain ``D[i, j] = min(t[j], D[i, j-1] + c[i, j])`` is solved in closed form with the prefix sums
``S`` of the row's costs, ``D[i, j] = S[j] + min_{k <= j}(t[k] - S[k])`` (a ``minimum.accumulate``).
Rows are pruned without losing exactness (as in PrunedDTW): an upper bound U is the cost of one valid
path (a coarse DTW's path, refined), a lower bound R[i] of the cost still to come after row i is the sum of
each later row's nearest-neighbour distance; a cell with ``D[i, j] + R[i] > U`` cannot be on an optimal path,
so each row is computed only over the columns still alive. For trajectories that follow each other this is
close to linear time; for unrelated ones it degrades to the full O(n*m). The result is the exact DTW, not
an approximation like fastdtw's; it differs from a cell-by-cell evaluation only by floating point rounding
(relative 1e-12 or better on metre-scale trajectories).

Sakoe-Chiba band: ``window=w`` allows cell (i, j) iff ``-w - max(0, n - m) <= j - i <= w + max(0, m - n)``.
For n == m this is the classic ``|i - j| <= w`` (w = 0 is the diagonal alone). For n != m the band is
widened on the longer sequence's side by ``|n - m|``, so that (n-1, m-1) is always reachable. This is
dtaidistance's band with its ``window = w + 1``.

Backends (``backend=``): "numba" runs the same pruned DP as compiled loops (dtw_numba.py: one cell per
iteration, the path from uint8 moves, one byte per kept cell); "numpy" is the row-vectorised version
above; "auto" (the default) is numba when it can be imported, else numpy. Both are exact. numba compiles
on the first call of a process (seconds; cached on disk), never at import.
"""

from __future__ import annotations

import importlib
import math
import time
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from server.evaluation.dtw_bounds import coarsen, dist, rest_lower_bound, skewed_band_dp

_PRUNE_MIN_CELLS = {"numpy": 40_000, "numba": 250_000}  # below this, bounds cost more than they save
_COARSE_LEN = 400  # the upper bound's coarse DTW has at most this many samples per sequence
_TOL = 1e-9  # relative slack on the bounds: rounding must never prune an optimal cell
_MAX_KEPT_CELLS = 50_000_000  # numpy: 400 MB of float64 kept for the path; beyond, dtw() refuses
_MAX_KEPT_BYTES = 400_000_000  # numba: 400 MB of uint8 moves kept for the path; beyond, dtw() refuses
_BACKENDS = ("auto", "numba", "numpy")


class DTWInputError(ValueError):
    """A DTW input is malformed: wrong shape, empty, non-finite, a bad window or backend name."""


class DTWBackendError(RuntimeError):
    """backend="numba" was asked for but numba cannot be imported."""


@dataclass(frozen=True)
class DTWResult:
    """The optimal warping between two sequences.

    Attributes:
        distance: cumulative Euclidean cost along the optimal path, in the inputs' units (metres).
        path: the optimal warping path, (i, j) index pairs from (0, 0) to (n-1, m-1), each step one of
            (0, 1), (1, 0), (1, 1).
        mean_distance: ``distance / len(path)``, the paper's mean DTW (metres).
    """

    distance: float
    path: list[tuple[int, int]]
    mean_distance: float


def dtw(a: np.ndarray, b: np.ndarray, window: int | None = None, backend: str = "auto") -> DTWResult:
    """Exact DTW with the optimal warping path.

    Args:
        a: (n, d) float array (or (n,) for d = 1), e.g. positions in metres.
        b: (m, d) float array (or (m,)), same d as ``a``.
        window: Sakoe-Chiba band half-width in samples (>= 0), widened by ``|n - m|`` on the longer
            side (see the module docstring); None for no band.
        backend: "auto", "numba" or "numpy" (see the module docstring); same result up to rounding.

    Returns:
        The distance, the path and the mean distance.

    Raises:
        DTWInputError: on wrong shapes, empty or non-finite inputs, a negative window, a bad backend, or
            when the path would need more than 400 MB (numpy: 5e7 live cells, numba: 4e8; only for long,
            unrelated sequences).
        DTWBackendError: backend="numba" without numba installed.
    """
    impl = _check_backend(backend)
    pa, pb = _check_pair(a, b, impl)
    distance, path = _solve(pa, pb, _check_window(window), True, impl)
    return DTWResult(distance=distance, path=path, mean_distance=distance / len(path))


def dtw_distance(a: np.ndarray, b: np.ndarray, window: int | None = None, backend: str = "auto") -> float:
    """Exact DTW distance without the path (same value as ``dtw(...).distance``; no path kept).

    Args:
        a: (n, d) float array (or (n,)).
        b: (m, d) float array (or (m,)), same d.
        window: Sakoe-Chiba band half-width in samples, as in ``dtw``.
        backend: "auto", "numba" or "numpy", as in ``dtw``.

    Returns:
        The cumulative Euclidean cost along the optimal warping path.

    Raises:
        DTWInputError: on wrong shapes, empty or non-finite inputs, a negative window or a bad backend.
        DTWBackendError: backend="numba" without numba installed.
    """
    impl = _check_backend(backend)
    pa, pb = _check_pair(a, b, impl)
    return _solve(pa, pb, _check_window(window), False, impl)[0]


def available_backends() -> tuple[str, ...]:
    """The backends that can run here: ("numba", "numpy") or ("numpy",)."""
    return ("numba", "numpy") if _numba_kernels() is not None else ("numpy",)


def warm_up(backend: str = "auto") -> float:
    """Compile (or load from numba's disk cache) the kernels with one tiny DTW; returns its seconds.

    The first numba call of a process pays this (seconds; more when nothing is cached); call it at start-up,
    off any event loop, so that a live DTW does not.
    """
    start = time.perf_counter()
    dtw(np.zeros((2, 2)), np.ones((3, 2)), backend=backend)
    return time.perf_counter() - start


def _numba_kernels() -> ModuleType | None:
    """The compiled kernels' module, or None without numba (importing it compiles nothing)."""
    try:
        return importlib.import_module(".dtw_numba", __package__)
    except ImportError:
        return None


def _check_backend(backend: str) -> str:
    """The backend that runs for ``backend``: "numba" or "numpy"."""
    if backend not in _BACKENDS:
        raise DTWInputError(f"backend must be one of {', '.join(_BACKENDS)}; got {backend!r}")
    if backend == "numpy":
        return "numpy"
    if _numba_kernels() is not None:
        return "numba"
    if backend == "auto":
        return "numpy"
    raise DTWBackendError("backend='numba' needs the numba package (pip install numba); or use 'numpy'")


def _check_pair(a: np.ndarray, b: np.ndarray, backend: str) -> tuple[np.ndarray, np.ndarray]:
    """Validate both inputs; return them as points.

    numba: (n, d) C-contiguous float64. numpy: complex for d <= 2 (|p - q| is then one call), real (n,)
    for d = 1, else (n, d).
    """
    a2, b2 = _check_sequence(a, "a"), _check_sequence(b, "b")
    if a2.shape[1] != b2.shape[1]:
        raise DTWInputError(f"a has d={a2.shape[1]} but b has d={b2.shape[1]}; both must be (n, d)")
    if backend == "numba":
        return np.require(a2, requirements=("C", "W")), np.require(b2, requirements=("C", "W"))  # one type
    if a2.shape[1] == 1:
        return a2[:, 0], b2[:, 0]
    if a2.shape[1] == 2:
        return a2[:, 0] + 1j * a2[:, 1], b2[:, 0] + 1j * b2[:, 1]
    return a2, b2


def _check_sequence(x: np.ndarray, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DTWInputError(f"{name} is not a numeric array: {exc}") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DTWInputError(f"{name} must be (n, d) or (n,), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise DTWInputError(f"{name} is empty (shape {arr.shape}); DTW needs at least one sample")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise DTWInputError(f"{name}[{i}, {j}] is {arr[i, j]}; DTW inputs must be finite")
    return arr


def _check_window(window: int | None) -> int | None:
    if window is None:
        return None
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 0:
        raise DTWInputError(f"window must be None or an int >= 0 (samples), got {window!r}")
    return int(window)


def _band_offsets(n: int, m: int, w: int | None) -> tuple[int, int]:
    """Allowed range [lo, hi] of j - i: the widened Sakoe-Chiba band (everything when w is None)."""
    if w is None:
        return -n, m
    return -w - max(0, n - m), w + max(0, m - n)


def _solve(a: np.ndarray, b: np.ndarray, w: int | None, keep: bool, backend: str):
    """Run the pruned DP; return (distance, path or None)."""
    n, m = len(a), len(b)
    if n * m < _PRUNE_MIN_CELLS[backend]:
        limits = np.full(n, np.inf)
    else:
        upper = _upper_bound(a, b, w, backend)
        limits = upper * (1 + _TOL) + _TOL - rest_lower_bound(a, b) * (1 - _TOL)
    distance, path = _run(a, b, w, limits, keep, None, backend)
    if not math.isfinite(distance) and np.isfinite(limits).any():  # never with valid bounds: stay exact
        distance, path = _run(a, b, w, np.full(n, np.inf), keep, None, backend)
    if not math.isfinite(distance):
        raise DTWInputError(f"DTW cost overflowed to {distance}; inputs are too large (rescale them)")
    return distance, path


def _run(a, b, w: int | None, limits: np.ndarray, keep: bool, cols: tuple | None, backend: str):
    """One DP (see _dp for the arguments) on ``backend``; (D[n-1, m-1] or inf, path or None)."""
    if backend == "numba":
        return _run_numba(a, b, w, limits, keep, cols)
    rows, distance = _dp(a, b, w, limits, keep, cols)
    return distance, (_backtrack(rows, len(a), len(b)) if rows is not None else None)


def _run_numba(a, b, w: int | None, limits: np.ndarray, keep: bool, cols: tuple | None):
    """_run on the compiled kernels; a and b are (n, d) float64."""
    n, m = len(a), len(b)
    bands = (*_band_offsets(n, m, w), *(cols or (np.zeros(n), np.full(n, m - 1))))
    kernels = _numba_kernels()
    assert kernels is not None  # _check_backend chose "numba" only with the kernels importable
    distance, path, full = kernels.run(a, b, bands, limits, keep, _MAX_KEPT_BYTES)
    if full:
        raise _too_big(n, m, _MAX_KEPT_BYTES // 10**6)
    return distance, path


def _too_big(n: int, m: int, megabytes: int) -> DTWInputError:
    return DTWInputError(
        f"dtw path for {n}x{m} samples needs over {megabytes} MB (little pruning: unrelated "
        "trajectories?); use dtw_distance, a window, or a lower rate"
    )


def _dp(a, b, w: int | None, limits: np.ndarray, keep_rows: bool, cols: tuple | None = None):
    """Row-by-row DP over live columns; cells with D > limits[i] are dropped. Returns (rows, D[n-1, m-1]).

    ``cols``: optional (lo, hi) arrays restricting row i to columns [lo[i], hi[i]] (the result is then
    the best path inside them). ``prev`` and ``cur`` are padded rows: ``prev[j + 1] = D[i-1, j]``, inf
    outside the live columns.
    """
    n, m, flat = len(a), len(b), b.ndim == 1
    off_lo, off_hi = _band_offsets(n, m, w)
    col_lo, col_hi = cols if cols is not None else (np.zeros(n, dtype=int), np.full(n, m - 1))
    rows: list[tuple[int, np.ndarray]] = []
    prev, cur = np.full(m + 1, math.inf), np.full(m + 1, math.inf)
    prev[0] = 0.0  # D[-1, -1] = 0, so that D[0, 0] = c[0, 0]
    (plo, phi), (clo, chi) = (-1, -1), (-1, -1)  # live columns of prev, and what cur holds from row i-2
    kept = 0
    for i in range(n):
        lim, bhi = limits[i], min(m - 1, i + off_hi, int(col_hi[i]))
        lo = max(plo, i + off_lo, 0, int(col_lo[i]))
        hi = min(phi + 1, bhi)  # columns with a diagonal or vertical move
        if lo > hi:  # only with broken bounds; the caller recomputes unpruned
            return None, math.inf
        row = _row(np.minimum(prev[lo : hi + 1], prev[lo + 1 : hi + 2]), dist(b[lo : hi + 1], a[i], flat))
        if row[-1] <= lim and hi < bhi:
            row = _extend(row, b[hi + 1 : bhi + 1], a[i], lim, flat)
        live = row <= lim
        first = int(live.argmax())
        if not live[first]:
            return None, math.inf
        last = len(row) - 1 - int(live[::-1].argmax())
        row = row[first : last + 1]
        cur[clo + 1 : chi + 2] = math.inf
        clo, chi = lo + first, lo + last
        cur[clo + 1 : chi + 2] = row
        if keep_rows:
            rows.append((clo, row))
            kept += len(row)
            if kept > _MAX_KEPT_CELLS:
                raise _too_big(n, m, _MAX_KEPT_CELLS * 8 // 10**6)
        prev, cur, (plo, phi), (clo, chi) = cur, prev, (clo, chi), (plo, phi)
    return (rows if keep_rows else None), (float(prev[m]) if phi == m - 1 else math.inf)


def _extend(row: np.ndarray, b_rest: np.ndarray, point, lim: float, flat: bool) -> np.ndarray:
    """Append the cells right of ``row`` that horizontal moves reach within ``lim`` (a few at a time)."""
    done = 0
    while row[-1] <= lim and done < len(b_rest):
        end = min(len(b_rest), done + len(row) + 8)
        more = np.add.accumulate(dist(b_rest[done:end], point, flat))
        more += row[-1]
        row, done = np.concatenate([row, more]), end
    return row


def _row(pred: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """One row of D from ``pred[k] = min(D[i-1, k-1], D[i-1, k])`` and the row's costs, over the same columns.

    With ``t = pred + cost`` and S the prefix sums of cost, the horizontal chain is
    ``D[j] = min_{k <= j}(t[k] + S[j] - S[k]) = S[j] + min_{k <= j}(t[k] - S[k])``.
    """
    s = np.add.accumulate(cost)
    pred += cost
    pred -= s
    np.minimum.accumulate(pred, out=pred)
    pred += s
    return pred


def _upper_bound(a: np.ndarray, b: np.ndarray, w: int | None, backend: str = "numpy") -> float:
    """Cost of one valid warping path inside the band, close to the optimal one (as fastdtw finds).

    A coarse DTW (block means of f samples) gives a path; the DP restricted to its cells (widened by one
    block) at full resolution gives the best path there.
    """
    n, m = len(a), len(b)
    f = max(1, math.ceil(max(n, m) / _COARSE_LEN))
    ca, cb = coarsen(a, f), coarsen(b, f)
    _, coarse_path = _run(ca, cb, None, np.full(len(ca), np.inf), True, None, backend)
    ci, cj = np.array(coarse_path).T
    qlo, qhi = np.full(len(ca), len(cb)), np.zeros(len(ca), dtype=int)
    np.minimum.at(qlo, ci, cj)
    np.maximum.at(qhi, ci, cj)
    coarse_row = np.arange(n) // f
    col_lo = np.maximum((qlo[coarse_row] - 1) * f, 0)
    col_hi = np.minimum((qhi[coarse_row] + 2) * f - 1, m - 1)
    if w is None and backend == "numpy":
        return skewed_band_dp(a, b, col_lo, col_hi)
    # inf when the band misses the window: then no pruning, still exact
    return _run(a, b, w, np.full(n, np.inf), False, (col_lo, col_hi), backend)[0]


def _backtrack(rows: list[tuple[int, np.ndarray]], n: int, m: int) -> list[tuple[int, int]]:
    """Walk back from (n-1, m-1) to (0, 0) along the cheapest stored predecessor (diagonal wins ties)."""

    def value(i: int, j: int) -> float:
        lo, vals = rows[i]
        return vals[j - lo] if lo <= j < lo + len(vals) else math.inf

    i, j = n - 1, m - 1
    path = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            diag, up, left = value(i - 1, j - 1), value(i - 1, j), value(i, j - 1)
            if diag <= up and diag <= left:
                i, j = i - 1, j - 1
            elif up <= left:
                i -= 1
            else:
                j -= 1
        path.append((i, j))
    path.reverse()
    return path
