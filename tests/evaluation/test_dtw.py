"""Exact DTW: against a plain O(n*m) reference, dtaidistance, and on edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.evaluation import dtw as dtw_module
from server.evaluation.dtw import DTWInputError, DTWResult, dtw, dtw_distance


def reference_dtw(a: np.ndarray, b: np.ndarray, window: int | None = None) -> float:
    """Cell-by-cell DTW with Euclidean costs and the module's widened Sakoe-Chiba band."""
    a = np.asarray(a, float).reshape(len(a), -1)
    b = np.asarray(b, float).reshape(len(b), -1)
    n, m = len(a), len(b)
    table = [[math.inf] * (m + 1) for _ in range(n + 1)]
    table[0][0] = 0.0
    for i in range(n):
        for j in range(m):
            if window is not None and not (-window - max(0, n - m) <= j - i <= window + max(0, m - n)):
                continue
            cost = math.sqrt(sum((x - y) ** 2 for x, y in zip(a[i], b[j], strict=True)))
            table[i + 1][j + 1] = cost + min(table[i][j], table[i][j + 1], table[i + 1][j])
    return table[n][m]


def following(n: int, m: int, d: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random-walk target (n, d) and a lagged, noisy follower (m, d) resampled to m samples."""
    rng = np.random.default_rng(seed)
    target = np.cumsum(rng.normal(0, 0.1, size=(n, d)), axis=0)
    idx = np.clip(np.linspace(-4, n - 5, m), 0, n - 1).astype(int)
    return target, target[idx] + rng.normal(0, 0.05, size=(m, d))


def assert_valid_path(result: DTWResult, a: np.ndarray, b: np.ndarray) -> None:
    a = np.asarray(a, float).reshape(len(a), -1)
    b = np.asarray(b, float).reshape(len(b), -1)
    path = np.array(result.path)
    assert tuple(path[0]) == (0, 0)
    assert tuple(path[-1]) == (len(a) - 1, len(b) - 1)
    steps = {tuple(s) for s in np.diff(path, axis=0)}
    assert steps <= {(0, 1), (1, 0), (1, 1)}
    cost = np.linalg.norm(a[path[:, 0]] - b[path[:, 1]], axis=1).sum()
    assert cost == pytest.approx(result.distance, rel=1e-9, abs=1e-12)
    assert result.mean_distance == pytest.approx(result.distance / len(path))


SHAPES = [(1, 1, 1), (1, 7, 2), (6, 1, 3), (13, 29, 2), (40, 40, 3), (31, 17, 1), (25, 25, 2)]


@pytest.mark.parametrize(("n", "m", "d"), SHAPES)
def test_matches_reference_on_random_input(n: int, m: int, d: int) -> None:
    rng = np.random.default_rng(n * 100 + m * 10 + d)
    a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    result = dtw(a, b)
    assert result.distance == pytest.approx(reference_dtw(a, b), rel=1e-12)
    assert dtw_distance(a, b) == pytest.approx(result.distance, rel=1e-12)
    assert_valid_path(result, a, b)


WINDOWED = [(20, 20, 0), (20, 20, 3), (15, 30, 0), (30, 15, 2), (9, 40, 5)]


@pytest.mark.parametrize(("n", "m", "window"), WINDOWED)
def test_window_matches_reference_band(n: int, m: int, window: int) -> None:
    rng = np.random.default_rng(window + n)
    a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
    result = dtw(a, b, window=window)
    assert result.distance == pytest.approx(reference_dtw(a, b, window), rel=1e-12)
    assert dtw_distance(a, b, window=window) == pytest.approx(result.distance, rel=1e-12)
    assert_valid_path(result, a, b)
    offsets = [j - i for i, j in result.path]
    assert min(offsets) >= -window - max(0, n - m)
    assert max(offsets) <= window + max(0, m - n)
    assert result.distance >= dtw_distance(a, b) - 1e-12  # a band can only cost more


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 12),
    m=st.integers(1, 12),
    d=st.integers(1, 3),
    window=st.none() | st.integers(0, 4),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_reference_property(n: int, m: int, d: int, window: int | None, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, d)) * 10, rng.normal(size=(m, d)) * 10
    result = dtw(a, b, window=window)
    assert result.distance == pytest.approx(reference_dtw(a, b, window), rel=1e-12, abs=1e-12)
    assert_valid_path(result, a, b)


PRUNED = [(230, 210, 2, None), (200, 260, 3, None), (240, 240, 2, 6), (250, 190, 1, None)]


@pytest.mark.parametrize(("n", "m", "d", "window"), PRUNED)
@pytest.mark.parametrize("kind", ["following", "unrelated"])
def test_pruned_sizes_match_reference(n: int, m: int, d: int, window: int | None, kind: str) -> None:
    # Large enough (n * m >= _PRUNE_MIN_CELLS) for the bounds and the pruning to run.
    assert n * m >= dtw_module._PRUNE_MIN_CELLS
    if kind == "following":
        a, b = following(n, m, d, seed=n)
    else:
        rng = np.random.default_rng(m)
        a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    result = dtw(a, b, window=window)
    assert result.distance == pytest.approx(reference_dtw(a, b, window), rel=1e-10)
    assert_valid_path(result, a, b)


def test_broken_upper_bound_still_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = following(220, 220, 2, seed=3)
    exact = dtw_distance(a, b)
    monkeypatch.setattr(dtw_module, "_upper_bound", lambda *args: exact * 0.5)
    assert dtw_distance(a, b) == pytest.approx(exact, rel=1e-12)
    assert dtw(a, b).distance == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("window", [None, 0, 10])
def test_agrees_with_dtaidistance(window: int | None) -> None:
    dtaidistance = pytest.importorskip("dtaidistance")
    from dtaidistance import dtw_ndim

    use_c = bool(dtaidistance.dtw.try_import_c())
    a, b = following(700, 650, 2, seed=7) if use_c else following(150, 140, 2, seed=7)
    their_window = None if window is None else window + 1  # their band is exclusive: see dtw.py
    theirs = dtw_ndim.distance(a, b, window=their_window, inner_dist="euclidean", use_c=use_c)
    assert dtw_distance(a, b, window=window) == pytest.approx(theirs, rel=1e-9)
    assert dtw(a, b, window=window).distance == pytest.approx(theirs, rel=1e-9)


def test_equal_sequences_cost_zero() -> None:
    a = following(300, 300, 3, seed=1)[0]
    result = dtw(a, a.copy())
    assert result.distance == 0.0
    assert result.mean_distance == 0.0
    assert result.path == [(i, i) for i in range(300)]


def test_length_one_sequences() -> None:
    assert dtw([[0.0, 0.0]], [[3.0, 4.0]]).distance == pytest.approx(5.0)
    result = dtw([[0.0, 0.0]], [[3.0, 4.0], [0.0, 1.0], [6.0, 8.0]])
    assert result.path == [(0, 0), (0, 1), (0, 2)]
    assert result.distance == pytest.approx(5.0 + 1.0 + 10.0)
    assert result.mean_distance == pytest.approx(16.0 / 3)


def test_one_dimensional_input_is_d1() -> None:
    a, b = np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([2.0, 3.0, 4.0])
    assert dtw(a, b).distance == pytest.approx(2.0)
    assert dtw(a, b).distance == pytest.approx(dtw(a[:, None], b[:, None]).distance)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_names_array_and_index(bad: float) -> None:
    a = np.zeros((5, 2))
    b = np.zeros((4, 2))
    b[3, 1] = bad
    with pytest.raises(DTWInputError, match=r"b\[3, 1\]"):
        dtw(a, b)
    with pytest.raises(ValueError, match=r"a\[3, 1\]"):
        dtw_distance(b, a)


@pytest.mark.parametrize(
    ("a", "b", "pattern"),
    [
        (np.zeros((3, 2)), np.zeros((3, 3)), "d=2 but b has d=3"),
        (np.zeros((0, 2)), np.zeros((3, 2)), "a is empty"),
        (np.zeros((3, 2, 1)), np.zeros((3, 2)), r"a must be \(n, d\)"),
        (np.float64(1.0), np.zeros(3), r"a must be \(n, d\)"),
        ([["x", "y"]], np.zeros((1, 2)), "not a numeric array"),
    ],
)
def test_bad_shapes_raise_clearly(a: object, b: object, pattern: str) -> None:
    with pytest.raises(DTWInputError, match=pattern):
        dtw(a, b)


@pytest.mark.parametrize("window", [-1, 1.5, True])
def test_bad_window(window: object) -> None:
    with pytest.raises(DTWInputError, match="window"):
        dtw(np.zeros((3, 2)), np.zeros((3, 2)), window=window)
