"""Latest-value fan-out to async subscribers: each subscriber sees the newest item, never a backlog."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestHub(Generic[T]):
    """Publish from the event loop (or via `publish_threadsafe` from any thread); subscribers iterate.

    A slow subscriber skips items: its 1-slot queue always holds the newest one.
    """

    def __init__(self) -> None:
        self._queues: set[asyncio.Queue[T]] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.latest: T | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    @property
    def subscribers(self) -> int:
        return len(self._queues)

    def publish(self, item: T) -> None:
        """Hand the item to every subscriber (event-loop thread only)."""
        self.latest = item
        for q in self._queues:
            if q.full():
                q.get_nowait()
            q.put_nowait(item)

    def publish_threadsafe(self, item: T) -> None:
        """Publish from another thread; a no-op before `bind()` or after the loop closed."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed between the check and the call
            loop.call_soon_threadsafe(self.publish, item)

    async def subscribe(self) -> AsyncIterator[T]:
        """Yield items as they come (the newest first if one was published before)."""
        q: asyncio.Queue[T] = asyncio.Queue(maxsize=1)
        if self.latest is not None:
            q.put_nowait(self.latest)
        self._queues.add(q)
        try:
            while True:
                yield await q.get()
        finally:
            self._queues.discard(q)
