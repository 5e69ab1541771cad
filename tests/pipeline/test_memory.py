"""DescriptorMemory: tau schedule, bounded set keeping the original, newest and most diverse."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.memory import DescriptorMemory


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
    original, x, y = _unit(rng), _unit(rng), _unit(rng)
    near_x = x + 0.01 * _unit(rng)
    mem = DescriptorMemory(max_size=3)
    mem.add(original)
    mem.add(x)
    mem.add(near_x)
    newest = y
    mem.add(newest)
    assert len(mem) == 3
    kept = np.stack([mem.original, *[mem.query()]])
    assert np.allclose(mem.original, original)
    # x and near_x were redundant: one of them went; the newest stayed.
    total = original + newest
    assert mem.similarity(total) > 0.7
    assert kept.shape == (2, 384)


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
