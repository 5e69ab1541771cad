"""An asyncio event loop on its own thread: the flight side runs there, away from the web server's loop.

A slow request handler (a big upload, a flood of malformed requests, JSON encoding for many clients) on the
web loop then cannot delay the setpoint stream, the watchdog or the link monitor.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


class LoopThread:
    """Owns one event loop running forever on a daemon thread until `stop()`."""

    def __init__(self, name: str) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_forever()

    def start(self) -> None:
        self._thread.start()

    async def run(self, coro: Coroutine[Any, Any, T]) -> T:
        """Run a coroutine on this loop and await its result from another loop."""
        if threading.current_thread() is self._thread:
            return await coro
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, self.loop))

    def call_soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Schedule fn(*args) on this loop from any thread; a no-op once the loop is closed."""
        if not self.loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(fn, *args)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop, join the thread, close the loop (cancelling what is left)."""
        if self.loop.is_closed():
            return
        self.call_soon(self.loop.stop)
        self._thread.join(timeout_s)
        if not self._thread.is_alive():
            for task in asyncio.all_tasks(self.loop):
                task.cancel()
            self.loop.run_until_complete(asyncio.sleep(0))
            self.loop.close()
