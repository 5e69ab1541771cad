"""Resampling trajectories onto a common clock and comparison plane."""

from __future__ import annotations

import numpy as np
import pytest

from server.evaluation.dtw import dtw
from server.evaluation.resample import (
    TrajectoryInputError,
    align_trajectories,
    common_clock,
    project,
    resample,
    sort_samples,
)


def helix(t: np.ndarray) -> np.ndarray:
    """An (n, 3) NED path: a circle of radius 5 m at 10 m altitude, climbing slowly (z down)."""
    return np.column_stack([5 * np.cos(0.2 * t), 5 * np.sin(0.2 * t), -10 - 0.1 * t])


def test_resample_is_exact_on_piecewise_linear_data() -> None:
    t = np.array([0.0, 1.0, 3.0])
    xyz = np.array([[0.0, 0.0, 0.0], [2.0, -1.0, 4.0], [6.0, 3.0, 0.0]])
    kept, values = resample(t, xyz, np.array([0.5, 2.0, 3.0]))
    np.testing.assert_array_equal(kept, [0.5, 2.0, 3.0])
    np.testing.assert_allclose(values, [[1.0, -0.5, 2.0], [4.0, 1.0, 2.0], [6.0, 3.0, 0.0]])


def test_resample_drops_times_outside_the_data() -> None:
    t = np.linspace(0.0, 10.0, 11)
    kept, values = resample(t, helix(t), np.array([-0.1, 0.0, 4.5, 10.0, 10.01]))
    np.testing.assert_array_equal(kept, [0.0, 4.5, 10.0])
    assert values.shape == (3, 3)


def test_resample_sorts_unsorted_input() -> None:
    t = np.array([2.0, 0.0, 1.0])
    xyz = np.array([[2.0, 20.0], [0.0, 0.0], [1.0, 10.0]])
    _, values = resample(t, xyz, np.array([0.5, 1.5]))
    np.testing.assert_allclose(values, [[0.5, 5.0], [1.5, 15.0]])


def test_duplicate_timestamps_are_merged_into_their_mean() -> None:
    t = np.array([0.0, 1.0, 1.0, 2.0])
    xyz = np.array([[0.0], [1.0], [3.0], [2.0]])
    ts, xs = sort_samples(t, xyz)
    np.testing.assert_array_equal(ts, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(xs[:, 0], [0.0, 2.0, 2.0])


def test_resample_accuracy_on_a_smooth_path() -> None:
    t = np.sort(np.random.default_rng(0).uniform(0, 30, 600))
    t_new = np.linspace(t[0], t[-1], 200)
    _, values = resample(t, helix(t), t_new)
    assert np.max(np.abs(values - helix(t_new))) < 0.01


@pytest.mark.parametrize(
    ("t", "xyz", "pattern"),
    [
        (np.array([0.0, np.nan]), np.zeros((2, 3)), r"times at index \(1,\) is nan"),
        (np.array([0.0, 1.0]), np.array([[0, 0, 0], [0, np.inf, 0]]), r"positions at index \(1, 1\)"),
        (np.array([0.0, 1.0]), np.zeros((3, 3)), r"must be \(2, d\) like"),
        (np.array([]), np.zeros((0, 3)), "non-empty"),
    ],
)
def test_resample_rejects_bad_input(t: np.ndarray, xyz: np.ndarray, pattern: str) -> None:
    with pytest.raises(TrajectoryInputError, match=pattern):
        resample(t, xyz, np.array([0.5]))


def test_common_clock_covers_the_overlap() -> None:
    t = common_clock(np.array([0.0, 5.0, 10.0]), np.array([2.05, 12.0]), rate_hz=10)
    assert t[0] == pytest.approx(2.05)
    assert t[-1] <= 10.0
    assert t[-1] > 10.0 - 0.1
    np.testing.assert_allclose(np.diff(t), 0.1)


def test_common_clock_includes_an_end_on_the_grid() -> None:
    t = common_clock(np.array([0.0, 1.0]), np.array([0.0, 1.0]), rate_hz=4)
    np.testing.assert_allclose(t, [0.0, 0.25, 0.5, 0.75, 1.0])


def test_common_clock_errors() -> None:
    with pytest.raises(TrajectoryInputError, match="do not overlap"):
        common_clock(np.array([0.0, 1.0]), np.array([2.0, 3.0]), rate_hz=10)
    with pytest.raises(TrajectoryInputError, match="rate_hz"):
        common_clock(np.array([0.0, 1.0]), np.array([0.0, 1.0]), rate_hz=0)


def test_project_planes() -> None:
    xyz = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(project(xyz), xyz[:, :2])
    np.testing.assert_array_equal(project(xyz, "xyz"), xyz)
    with pytest.raises(TrajectoryInputError, match="plane"):
        project(xyz, "xz")
    with pytest.raises(TrajectoryInputError, match=r"\(n, 3\)"):
        project(xyz[:, :2])


@pytest.mark.parametrize(("plane", "d"), [("xy", 2), ("xyz", 3)])
def test_align_trajectories_on_different_clocks(plane: str, d: int) -> None:
    rng = np.random.default_rng(1)
    t_drone = np.sort(rng.uniform(0.0, 40.0, 1500))  # jittery telemetry clock
    t_target = np.arange(3.0, 60.0, 1 / 30)  # a 30 Hz truth stream that starts later
    t, a, b = align_trajectories(t_drone, helix(t_drone), t_target, helix(t_target), rate_hz=10, plane=plane)
    assert t[0] >= 3.0
    assert t[-1] <= t_drone.max()
    np.testing.assert_allclose(np.diff(t), 0.1)
    assert a.shape == b.shape == (len(t), d)
    np.testing.assert_allclose(a, helix(t)[:, :d], atol=0.01)
    np.testing.assert_allclose(b, helix(t)[:, :d], atol=0.01)
    assert dtw(a, b).mean_distance < 0.01  # the same path seen on two clocks


def test_align_trajectories_plane_changes_the_distance() -> None:
    t = np.linspace(0.0, 10.0, 101)
    drone = helix(t)
    target = drone + np.array([0.0, 0.0, 10.0])  # straight below the drone
    _, a, b = align_trajectories(t, drone, t, target)
    assert dtw(a, b).mean_distance == pytest.approx(0.0, abs=1e-9)
    _, a3, b3 = align_trajectories(t, drone, t, target, plane="xyz")
    assert dtw(a3, b3).mean_distance == pytest.approx(10.0)
