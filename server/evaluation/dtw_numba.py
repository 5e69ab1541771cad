"""Compiled kernels of server.evaluation.dtw's numba backend: the pruned, banded DP and its backtracking.

Imported by dtw.py only when that backend runs (never at dtw.py's import). The kernels are lazily
compiled: the first call in a process compiles them, or loads them from numba's on-disk cache
(``cache=True``), in seconds; later calls run at machine speed.

One cell per loop iteration, ``D[i, j] = c[i, j] + min(D[i-1, j-1], D[i-1, j], D[i, j-1])`` with two
rolling float64 rows; with ``keep`` each kept cell also stores its move in one uint8 (0 diagonal, 1 up,
2 left; diagonal wins ties, then up), so the path costs one byte per kept cell instead of eight. Rows are
pruned exactly as in dtw.py's numpy DP: row i spans the columns from the previous row's first live
column to its last cell with ``D <= limits[i]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

OK, DEAD, FULL = 0, 1, 2  # dp() status: done; no live cell in a row (bounds broken); direction cap hit
_DIAG, _UP, _LEFT = 0, 1, 2


@njit(cache=True, nogil=True)
def _cost(a: np.ndarray, i: int, b: np.ndarray, j: int) -> float:
    """Euclidean distance between a[i] and b[j] ((n, d) and (m, d) float64)."""
    d = a.shape[1]
    if d == 1:
        return abs(a[i, 0] - b[j, 0])
    if d == 2:
        x, y = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1]
        return math.sqrt(x * x + y * y)
    s = 0.0
    for k in range(d):
        t = a[i, k] - b[j, k]
        s += t * t
    return math.sqrt(s)


@njit(cache=True, nogil=True)
def _row(a, b, i, lo, hi_pred, bhi, lim, prev, cur, moves, keep) -> int:
    """Set cur[j + 1] = D[i, j] from column lo on; return the last column computed.

    Columns past ``hi_pred`` have only a horizontal move, so the row stops at the first of them whose left
    neighbour exceeds ``lim`` (``bhi`` at the latest). With ``keep``, moves[j] = the cell's move.
    """
    left = math.inf
    j = lo
    while j <= bhi:
        if j > hi_pred and left > lim:
            break
        diag, up = prev[j], prev[j + 1]
        vertical = up < diag  # selects, not branches: the moves are data-dependent
        du = up if vertical else diag
        horizontal = left < du
        if keep:
            moves[j] = _LEFT if horizontal else (_UP if vertical else _DIAG)
        left = (left if horizontal else du) + _cost(a, i, b, j)
        cur[j + 1] = left
        j += 1
    return j - 1


@njit(cache=True, nogil=True)
def _live(cur: np.ndarray, lo: int, end: int, lim: float) -> tuple[int, int]:
    """First and last column in [lo, end] with D <= lim ((lo, lo - 1) if none); the rest set to inf."""
    first, last = lo, end
    while first <= end and not cur[first + 1] <= lim:
        cur[first + 1] = math.inf
        first += 1
    while last >= first and not cur[last + 1] <= lim:
        cur[last + 1] = math.inf
        last -= 1
    return first, last


@njit(cache=True, nogil=True)
def _append(dirs: np.ndarray, pos: int, row: np.ndarray, cap: int) -> np.ndarray:
    """dirs[pos : pos + len(row)] = row, growing dirs (doubling, at most to cap); empty if over cap."""
    need = pos + row.size
    if need > dirs.size:
        if need > cap:
            return np.empty(0, np.uint8)
        grown = np.empty(min(cap, max(2 * dirs.size, need)), np.uint8)
        grown[:pos] = dirs[:pos]
        dirs = grown
    dirs[pos:need] = row
    return dirs


@njit(cache=True, nogil=True)
def dp(a, b, off_lo, off_hi, col_lo, col_hi, limits, keep, cap):
    """Pruned DP over the band ``off_lo <= j - i <= off_hi`` and columns [col_lo[i], col_hi[i]].

    Args:
        a, b: (n, d) and (m, d) float64 C-contiguous points.
        off_lo, off_hi: the band's range of j - i (ints).
        col_lo, col_hi: (n,) int64 column limits per row.
        limits: (n,) float64; cells of row i with D > limits[i] are dropped (inf: no pruning).
        keep: store the moves (for the path).
        cap: most direction bytes to store; beyond, the status is FULL.

    Returns:
        (D[n-1, m-1] or inf, status, dirs (uint8), row_ptr ((n,) int64: the move of cell (i, j) is
        dirs[row_ptr[i] + j])).
    """
    n, m = a.shape[0], b.shape[0]
    prev, cur = np.full(m + 1, math.inf), np.full(m + 1, math.inf)
    prev[0] = 0.0  # D[-1, -1] = 0, so that D[0, 0] = c[0, 0]
    moves = np.empty(m if keep else 0, np.uint8)  # this row's moves, by column
    dirs = np.empty(min(cap, 16 * (n + m) + 1024) if keep else 0, np.uint8)
    row_ptr = np.zeros(n, np.int64)
    plo, phi, clo, chi, pos = -1, -1, -1, -1, 0  # live columns of prev, what cur holds (row i-2)
    for i in range(n):
        lo = max(plo, i + off_lo, 0, col_lo[i])
        bhi = min(m - 1, i + off_hi, col_hi[i])
        cur[clo + 1 : chi + 2] = math.inf
        cur[0] = math.inf
        end = _row(a, b, i, lo, min(phi + 1, bhi), bhi, limits[i], prev, cur, moves, keep)
        first, last = _live(cur, lo, end, limits[i])
        if first > last:
            return math.inf, DEAD, dirs, row_ptr
        if keep:
            dirs = _append(dirs, pos, moves[first : last + 1], cap)
            if dirs.size == 0:
                return math.inf, FULL, dirs, row_ptr
            row_ptr[i] = pos - first
            pos += last - first + 1
        prev, cur = cur, prev
        plo, phi, clo, chi = first, last, plo, phi
    return (prev[m] if phi == m - 1 else math.inf), OK, dirs, row_ptr


@njit(cache=True, nogil=True)
def backtrack(dirs: np.ndarray, row_ptr: np.ndarray, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The path from (0, 0) to (n-1, m-1) that dp()'s stored moves give: (L,) int64 rows and columns."""
    ii, jj = np.empty(n + m - 1, np.int64), np.empty(n + m - 1, np.int64)
    i, j, k = n - 1, m - 1, 0
    ii[0], jj[0] = i, j
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            move = dirs[row_ptr[i] + j]
            if move != _LEFT:
                i -= 1
            if move != _UP:
                j -= 1
        k += 1
        ii[k], jj[k] = i, j
    return ii[k::-1].copy(), jj[k::-1].copy()


def run(a: np.ndarray, b: np.ndarray, bands: tuple, limits: np.ndarray, keep: bool, cap: int):
    """One DP and, with ``keep``, its path: (D[n-1, m-1] or inf, [(i, j), ...] or None, cap hit).

    ``bands``: (off_lo, off_hi, col_lo, col_hi) as dp() takes them (col_lo/col_hi: any (n,) ints).
    """
    n, m = len(a), len(b)
    off_lo, off_hi, col_lo, col_hi = bands
    cols = np.asarray(col_lo, np.int64), np.asarray(col_hi, np.int64)
    distance, status, dirs, row_ptr = dp(a, b, off_lo, off_hi, *cols, limits, keep, cap)
    if not keep or status != OK or not math.isfinite(distance):
        return distance, None, status == FULL
    rows, columns = backtrack(dirs, row_ptr, n, m)
    return distance, list(zip(rows.tolist(), columns.tolist(), strict=True)), False
