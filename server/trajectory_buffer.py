"""A bounded, decimating buffer of a run's truth samples (drone and target positions), for its DTW scores.

The run record on disk keeps every sample (truth.csv); this buffer keeps what the scores need in memory
and never grows past `max_rows`: samples closer than `min_dt_s` to the last kept one are skipped, and when
the buffer fills, every second row is dropped and `min_dt_s` doubles. The DTW resamples to 10 Hz
(server.evaluation.score.follow_dtw), so the default 20 Hz loses nothing the score sees; a 4-hour run still
fits at 20 Hz (288 000 rows of 7 float64, 16 MB), and a longer one degrades to 10 Hz, 5 Hz ... instead of
growing.
"""

from __future__ import annotations

import numpy as np

COLUMNS = ("t", "drone_n", "drone_e", "drone_d", "target_n", "target_e", "target_d")


class TrajectoryBuffer:
    """Rows of (t s, drone NED m x3, target NED m x3), t increasing. Not thread-safe (callers lock).

    Args:
        min_dt_s: least spacing of kept samples, s (doubles each time the buffer fills).
        max_rows: the most rows ever held.
    """

    def __init__(self, *, min_dt_s: float = 0.05, max_rows: int = 288_000) -> None:
        if min_dt_s <= 0.0 or max_rows < 16:
            raise ValueError("min_dt_s must be > 0 and max_rows >= 16")
        self.min_dt_s = float(min_dt_s)
        self.max_rows = int(max_rows)
        self._rows = np.empty((min(1024, self.max_rows), len(COLUMNS)), np.float64)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, row: tuple[float, ...]) -> bool:
        """Keep one sample (7 finite floats, t first) unless it is closer than min_dt_s to the last one or
        earlier than it. Returns whether it was kept."""
        if self._n and row[0] < self._rows[self._n - 1, 0] + self.min_dt_s:
            return False
        if self._n == len(self._rows):
            if self._n < self.max_rows:
                grown = np.empty((min(2 * self._n, self.max_rows), len(COLUMNS)), np.float64)
                grown[: self._n] = self._rows[: self._n]
                self._rows = grown
            else:
                self._halve()
        self._rows[self._n] = row
        self._n += 1
        return True

    def _halve(self) -> None:
        kept = self._rows[: self._n : 2]
        self._n = len(kept)
        self._rows[: self._n] = kept.copy()
        self.min_dt_s *= 2.0

    def all(self) -> np.ndarray:
        """(n, 7) float64 copy of every kept row."""
        return self._rows[: self._n].copy()

    def recent(self, window_s: float) -> np.ndarray:
        """(k, 7) float64 copy of the rows of the last `window_s` seconds (up to the newest row)."""
        if not self._n:
            return self._rows[:0].copy()
        t = self._rows[: self._n, 0]
        start = int(np.searchsorted(t, t[-1] - window_s, side="left"))
        return self._rows[start : self._n].copy()
