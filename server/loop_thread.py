"""An asyncio event loop on its own thread: the flight side runs there, away from the web server's loop.

A slow request handler (a big upload, a flood of malformed requests, JSON encoding for many clients) on the
web loop then cannot delay the setpoint stream, the watchdog or the link monitor.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from server.pipeline.priority import name_this_thread, raise_fast_path, set_this_thread_nice, thread_nice

T = TypeVar("T")


class LoopThread:
    """Owns one event loop running forever on a daemon thread until `stop()`.

    priority: the loop's thread lowers its nice value by this much (where permitted,
    server.pipeline.priority); realtime: then it runs SCHED_RR at this priority (0: not); the threads of
    its default executor (asyncio.to_thread) go back to the normal policy and the nice value the loop
    started with: they run the slow side work (scores, files), not the loop's.
    """

    def __init__(self, name: str, priority: int = 0, realtime: int = 0) -> None:
        self.loop = asyncio.new_event_loop()
        self.name, self.priority, self.realtime = name, int(priority), int(realtime)
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)

    def _main(self) -> None:
        name_this_thread()
        asyncio.set_event_loop(self.loop)
        base = thread_nice()
        if raise_fast_path(self.priority, self.realtime, f"the {self.name} loop") and base is not None:
            pool = ThreadPoolExecutor(
                thread_name_prefix=f"{self.name}-pool", initializer=set_this_thread_nice, initargs=(base,)
            )
            self.loop.set_default_executor(pool)
        self.loop.run_forever()
        # stopped: cancel what is left and close, on this thread (the caller of stop() may run a loop)
        for task in asyncio.all_tasks(self.loop):
            task.cancel()
        self.loop.run_until_complete(asyncio.sleep(0))
        self.loop.close()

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
