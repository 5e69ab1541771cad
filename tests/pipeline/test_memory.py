"""DescriptorMemory: tau schedule, bounded set keeping the original, newest and most diverse."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.memory import DescriptorMemory, unit_mean


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=384).astype(np.float32)
    return v / np.linalg.norm(v)


def test_due_every_tau_frames() -> None:
    mem = DescriptorMemory(tau_frames=5, max_size=4)
    assert mem.due(0)
    mem.add(np.ones(384), frame_index=10)
    assert not mem.due(14)
    assert mem.due(15)
    mem.mark(15)
    assert not mem.due(19)


def test_query_is_unit_mean_including_the_original() -> None:
    rng = np.random.default_rng(0)
    a, b = _unit(rng), _unit(rng)
    mem = DescriptorMemory(max_size=4)
    mem.add(a * 3.0)
    mem.add(b)
    q = mem.query()
    expected = (a + b) / np.linalg.norm(a + b)
    assert q.shape == (384,)
    assert q.dtype == np.float32
    assert np.allclose(q, expected, atol=1e-5)
    assert mem.similarity(expected * 2) == pytest.approx(1.0, abs=1e-5)
    assert mem.similarity(-expected) == pytest.approx(-1.0, abs=1e-5)


def test_bounded_keeps_original_newest_and_drops_the_most_redundant() -> None:
    rng = np.random.default_rng(1)
    original, diverse, x, newest = _unit(rng), _unit(rng), _unit(rng), _unit(rng)
    near_x = x + 0.01 * _unit(rng)
    mem = DescriptorMemory(max_size=4)
    # The oldest non-original entry is the diverse one: dropping the oldest would drop it, not x or near_x.
    for d in (original, diverse, x, near_x):
        mem.add(d)
    assert np.allclose(mem.query(), unit_mean([original, diverse, x, near_x]), atol=1e-6)
    mem.add(newest)
    assert len(mem) == 4
    assert np.allclose(mem.original, original)
    # The query is the unit mean of exactly what is kept: the original, the diverse one, the newest and one
    # of the redundant pair x, near_x.
    kept_sets = ([original, diverse, near_x, newest], [original, diverse, x, newest])
    assert any(np.allclose(mem.query(), unit_mean(kept), atol=1e-6) for kept in kept_sets)


def test_reset_and_errors() -> None:
    mem = DescriptorMemory()
    with pytest.raises(ValueError, match="empty"):
        mem.query()
    with pytest.raises(ValueError, match="shape"):
        mem.add(np.ones(3))
    with pytest.raises(ValueError, match="non-zero"):
        mem.add(np.zeros(384))
    with pytest.raises(ValueError, match="tau_frames"):
        DescriptorMemory(tau_frames=0)
    mem.reset(np.ones(384))
    assert len(mem) == 1
    assert mem.due(0)
