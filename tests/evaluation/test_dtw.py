"""Exact DTW, both backends: against a plain O(n*m) reference, dtaidistance, and on edge cases."""

from __future__ import annotations

import functools
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.evaluation import dtw as dtw_module
from server.evaluation.dtw import (
    DTWBackendError,
    DTWInputError,
    DTWResult,
    available_backends,
    dtw,
    dtw_distance,
    warm_up,
)

BACKENDS = [
    "numpy",
    pytest.param(
        "numba", marks=pytest.mark.skipif("numba" not in available_backends(), reason="numba not installed")
    ),
]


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


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("n", "m", "d"), SHAPES)
def test_matches_reference_on_random_input(n: int, m: int, d: int, backend: str) -> None:
    rng = np.random.default_rng(n * 100 + m * 10 + d)
    a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    result = dtw(a, b, backend=backend)
    assert result.distance == pytest.approx(reference_dtw(a, b), rel=1e-12)
    assert dtw_distance(a, b, backend=backend) == pytest.approx(result.distance, rel=1e-12)
    assert_valid_path(result, a, b)


WINDOWED = [(20, 20, 0), (20, 20, 3), (15, 30, 0), (30, 15, 2), (9, 40, 5)]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("n", "m", "window"), WINDOWED)
def test_window_matches_reference_band(n: int, m: int, window: int, backend: str) -> None:
    rng = np.random.default_rng(window + n)
    a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
    result = dtw(a, b, window=window, backend=backend)
    assert result.distance == pytest.approx(reference_dtw(a, b, window), rel=1e-12)
    assert dtw_distance(a, b, window=window, backend=backend) == pytest.approx(result.distance, rel=1e-12)
    assert_valid_path(result, a, b)
    offsets = [j - i for i, j in result.path]
    assert min(offsets) >= -window - max(0, n - m)
    assert max(offsets) <= window + max(0, m - n)
    assert result.distance >= dtw_distance(a, b, backend=backend) - 1e-12  # a band can only cost more


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 12),
    m=st.integers(1, 12),
    d=st.integers(1, 3),
    window=st.none() | st.integers(0, 4),
    seed=st.integers(0, 2**32 - 1),
)
def test_matches_reference_property(
    n: int, m: int, d: int, window: int | None, seed: int, backend: str
) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, d)) * 10, rng.normal(size=(m, d)) * 10
    result = dtw(a, b, window=window, backend=backend)
    assert result.distance == pytest.approx(reference_dtw(a, b, window), rel=1e-12, abs=1e-12)
    assert_valid_path(result, a, b)


PRUNED = [(230, 210, 2, None), (200, 260, 3, None), (240, 240, 2, 6), (250, 190, 1, None)]


@functools.cache
def pruned_case(
    n: int, m: int, d: int, window: int | None, kind: str
) -> tuple[np.ndarray, np.ndarray, float]:
    """Inputs and reference distance of a PRUNED case (the pure-Python reference runs once per case)."""
    if kind == "following":
        a, b = following(n, m, d, seed=n)
    else:
        rng = np.random.default_rng(m)
        a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    return a, b, reference_dtw(a, b, window)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("n", "m", "d", "window"), PRUNED)
@pytest.mark.parametrize("kind", ["following", "unrelated"])
def test_pruned_sizes_match_reference(
    n: int, m: int, d: int, window: int | None, kind: str, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Both backends prune from 40_000 cells here, so the bounds and the pruning run at these sizes.
    monkeypatch.setitem(dtw_module._PRUNE_MIN_CELLS, backend, 40_000)
    bounds = []
    real_upper_bound = dtw_module._upper_bound

    def spy(*args: object) -> float:
        bounds.append(real_upper_bound(*args))
        return bounds[-1]

    monkeypatch.setattr(dtw_module, "_upper_bound", spy)
    a, b, expected = pruned_case(n, m, d, window, kind)
    result = dtw(a, b, window=window, backend=backend)
    assert bounds, "the pruning bounds did not run"
    assert bounds[0] >= result.distance * (1 - 1e-12)  # a valid upper bound
    assert result.distance == pytest.approx(expected, rel=1e-10)
    assert_valid_path(result, a, b)


@pytest.mark.parametrize("backend", BACKENDS)
def test_broken_upper_bound_still_exact(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(dtw_module._PRUNE_MIN_CELLS, backend, 40_000)
    a, b = following(220, 220, 2, seed=3)
    exact = dtw_distance(a, b, backend=backend)
    monkeypatch.setattr(dtw_module, "_upper_bound", lambda *args: exact * 0.5)
    assert dtw_distance(a, b, backend=backend) == pytest.approx(exact, rel=1e-12)
    assert dtw(a, b, backend=backend).distance == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("window", [None, 8])
def test_backends_agree_on_paths(window: int | None) -> None:
    if "numba" not in available_backends():
        pytest.skip("numba not installed")
    a, b = following(600, 560, 2, seed=11)  # above both backends' pruning thresholds
    ours, theirs = dtw(a, b, window=window, backend="numba"), dtw(a, b, window=window, backend="numpy")
    assert ours.distance == pytest.approx(theirs.distance, rel=1e-12)
    assert ours.path == theirs.path
    assert_valid_path(ours, a, b)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("window", [None, 0, 10])
def test_agrees_with_dtaidistance(window: int | None, backend: str) -> None:
    dtaidistance = pytest.importorskip("dtaidistance")
    from dtaidistance import dtw_ndim

    use_c = bool(dtaidistance.dtw.try_import_c())
    a, b = following(700, 650, 2, seed=7) if use_c else following(150, 140, 2, seed=7)
    their_window = None if window is None else window + 1  # their band is exclusive: see dtw.py
    theirs = dtw_ndim.distance(a, b, window=their_window, inner_dist="euclidean", use_c=use_c)
    assert dtw_distance(a, b, window=window, backend=backend) == pytest.approx(theirs, rel=1e-9)
    assert dtw(a, b, window=window, backend=backend).distance == pytest.approx(theirs, rel=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_path_memory_cap_refuses(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dtw_module, "_MAX_KEPT_CELLS", 5_000)
    monkeypatch.setattr(dtw_module, "_MAX_KEPT_BYTES", 5_000)
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(100, 2)), rng.normal(size=(100, 2))  # 1e4 cells, unpruned
    with pytest.raises(DTWInputError, match=r"100x100 samples needs over 0 MB"):
        dtw(a, b, backend=backend)
    assert dtw_distance(a, b, backend=backend) == pytest.approx(reference_dtw(a, b), rel=1e-12)
    assert dtw(a, b, window=10, backend=backend).distance > 0  # a band keeps few enough cells


@pytest.mark.parametrize("backend", BACKENDS)
def test_equal_sequences_cost_zero(backend: str) -> None:
    a = following(300, 300, 3, seed=1)[0]
    result = dtw(a, a.copy(), backend=backend)
    assert result.distance == 0.0
    assert result.mean_distance == 0.0
    assert result.path == [(i, i) for i in range(300)]


@pytest.mark.parametrize("backend", BACKENDS)
def test_length_one_sequences(backend: str) -> None:
    assert dtw([[0.0, 0.0]], [[3.0, 4.0]], backend=backend).distance == pytest.approx(5.0)
    result = dtw([[0.0, 0.0]], [[3.0, 4.0], [0.0, 1.0], [6.0, 8.0]], backend=backend)
    assert result.path == [(0, 0), (0, 1), (0, 2)]
    assert result.distance == pytest.approx(5.0 + 1.0 + 10.0)
    assert result.mean_distance == pytest.approx(16.0 / 3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_dimensional_input_is_d1(backend: str) -> None:
    a, b = np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([2.0, 3.0, 4.0])
    assert dtw(a, b, backend=backend).distance == pytest.approx(2.0)
    assert dtw(a, b, backend=backend).distance == pytest.approx(dtw(a[:, None], b[:, None]).distance)


@pytest.mark.parametrize("backend", BACKENDS)
def test_read_only_and_strided_inputs(backend: str) -> None:
    a, b = following(50, 40, 3, seed=2)
    a.setflags(write=False)
    expected = reference_dtw(a[:, ::2], b[:, ::2])
    assert dtw(a[:, ::2], b[:, ::2], backend=backend).distance == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_names_array_and_index(bad: float, backend: str) -> None:
    a = np.zeros((5, 2))
    b = np.zeros((4, 2))
    b[3, 1] = bad
    with pytest.raises(DTWInputError, match=r"b\[3, 1\]"):
        dtw(a, b, backend=backend)
    with pytest.raises(ValueError, match=r"a\[3, 1\]"):
        dtw_distance(b, a, backend=backend)


@pytest.mark.filterwarnings("ignore:overflow encountered", "ignore:invalid value encountered")
@pytest.mark.parametrize("backend", BACKENDS)
def test_overflowing_costs_raise(backend: str) -> None:
    a, b = np.full((3, 2), 1e308), np.full((3, 2), -1e308)
    with pytest.raises(DTWInputError, match="overflowed"):
        dtw_distance(a, b, backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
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
def test_bad_shapes_raise_clearly(a: object, b: object, pattern: str, backend: str) -> None:
    with pytest.raises(DTWInputError, match=pattern):
        dtw(a, b, backend=backend)


@pytest.mark.parametrize("window", [-1, 1.5, True])
def test_bad_window(window: object) -> None:
    with pytest.raises(DTWInputError, match="window"):
        dtw(np.zeros((3, 2)), np.zeros((3, 2)), window=window)


def test_bad_backend_name() -> None:
    with pytest.raises(DTWInputError, match="backend must be one of auto, numba, numpy; got 'cuda'"):
        dtw_distance(np.zeros((3, 2)), np.zeros((3, 2)), backend="cuda")


def test_without_numba_auto_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "numba", None)  # makes `import numba` raise ImportError
    monkeypatch.delitem(sys.modules, "server.evaluation.dtw_numba", raising=False)
    a, b = following(30, 20, 2, seed=4)
    assert available_backends() == ("numpy",)
    assert dtw(a, b).distance == pytest.approx(reference_dtw(a, b), rel=1e-12)
    with pytest.raises(DTWBackendError, match="pip install numba"):
        dtw(a, b, backend="numba")


@pytest.mark.slow
def test_import_compiles_nothing() -> None:
    if "numba" not in available_backends():
        pytest.skip("numba not installed")
    code = (
        "import sys\n"
        "import server.evaluation.dtw\n"
        "assert 'numba' not in sys.modules, 'dtw.py imported numba'\n"
        "from server.evaluation import dtw_numba\n"
        "assert not dtw_numba.dp.signatures and not dtw_numba.backtrack.signatures, 'compiled at import'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("backend", BACKENDS)
def test_warm_up_runs_the_backend(backend: str) -> None:
    assert 0.0 < warm_up(backend) < 600.0
    assert warm_up(backend) < 1.0  # compiled (or loaded) once per process
