"""Descriptor memory (the paper's automatic re-detection): what the tracked object has looked like.

Every tau frames the session pools the DINO features inside the tracked region and adds the descriptor
here. The memory keeps the original query descriptor for good, plus a bounded set of the others: when
full it always keeps the newest and drops the most redundant entry (the one most similar to another),
so what stays is the newest plus the most diverse views. The re-detection query is the unit mean of all.
"""

from __future__ import annotations

import numpy as np

DESCRIPTOR_DIM = 384


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float32).reshape(-1)
    if v.shape != (DESCRIPTOR_DIM,):
        raise ValueError(f"a descriptor must have shape ({DESCRIPTOR_DIM},), got {v.shape}")
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError("a descriptor must be finite and non-zero")
    return v / n


def unit_mean(descriptors: list[np.ndarray]) -> np.ndarray:
    """The unit mean of unit-normalised (384,) descriptors (what DescriptorMemory.query gives for them)."""
    if not descriptors:
        raise ValueError("descriptor memory is empty")
    return _unit(np.mean(np.stack([_unit(d) for d in descriptors]), axis=0))


class DescriptorMemory:
    """A bounded set of unit (384,) float32 descriptors of one object.

    The first descriptor added after construction or `reset` is the original (the query's) and is never
    dropped. `max_size` counts every entry, the original included.
    """

    def __init__(self, tau_frames: int = 10, max_size: int = 32) -> None:
        """Args:
        tau_frames: frames between memory updates (>= 1).
        max_size: most descriptors kept, original included (>= 2).
        """
        if tau_frames < 1:
            raise ValueError(f"tau_frames must be >= 1 (got {tau_frames})")
        if max_size < 2:
            raise ValueError(f"max_size must be >= 2 (got {max_size})")
        self.tau_frames = int(tau_frames)
        self.max_size = int(max_size)
        self._items: list[np.ndarray] = []
        self._last_frame: int | None = None

    def __len__(self) -> int:
        return len(self._items)

    @property
    def original(self) -> np.ndarray | None:
        """The query's descriptor, (384,) float32, or None when empty."""
        return self._items[0] if self._items else None

    def due(self, frame_index: int) -> bool:
        """True when `frame_index` is at least tau frames after the last `mark`/`add` with a frame index."""
        return self._last_frame is None or frame_index - self._last_frame >= self.tau_frames

    def mark(self, frame_index: int) -> None:
        """Record that an update was started on `frame_index` (restarts the tau count)."""
        self._last_frame = int(frame_index)

    def add(self, descriptor: np.ndarray, frame_index: int | None = None) -> None:
        """Add a descriptor (normalised here); the first one after reset becomes the original.

        Args:
            descriptor: (384,) float array, any non-zero norm.
            frame_index: the frame it was pooled on (restarts the tau count) or None.
        """
        self._items.append(_unit(descriptor))
        if frame_index is not None:
            self.mark(frame_index)
        if len(self._items) > self.max_size:
            self._items.pop(self._most_redundant())

    def query(self) -> np.ndarray:
        """The unit mean of every entry (the original included): (384,) float32.

        Raises:
            ValueError: the memory is empty.
        """
        return unit_mean(self._items)

    def similarity(self, descriptor: np.ndarray) -> float:
        """Cosine similarity of a descriptor to `query()`, in [-1, 1]."""
        return float(np.dot(self.query(), _unit(descriptor)))

    def reset(self, original: np.ndarray | None = None) -> None:
        """Forget everything; start again from `original` when given."""
        self._items = []
        self._last_frame = None
        if original is not None:
            self.add(original)

    def _most_redundant(self) -> int:
        """Index of the entry, neither the original (0) nor the newest (-1), most similar to another."""
        stack = np.stack(self._items)
        sims = stack @ stack.T
        np.fill_diagonal(sims, -np.inf)
        candidates = np.arange(1, len(self._items) - 1)
        return int(candidates[np.argmax(sims[candidates].max(axis=1))])
