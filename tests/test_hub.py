"""LatestHub: newest-value fan-out to async subscribers, from the loop and from other threads."""

from __future__ import annotations

import asyncio
import threading

import pytest

from server.hub import LatestHub


async def _until_subscribed(hub: LatestHub[int], n: int) -> None:
    for _ in range(1000):
        if hub.subscribers >= n:
            return
        await asyncio.sleep(0.001)
    raise AssertionError(f"only {hub.subscribers} of {n} subscribers")


async def _take(hub: LatestHub[int], n: int, timeout_s: float = 2.0) -> list[int]:
    out: list[int] = []

    async def consume() -> None:
        async for item in hub.subscribe():
            out.append(item)
            if len(out) == n:
                return

    await asyncio.wait_for(consume(), timeout_s)
    return out


def test_every_subscriber_gets_each_item_when_it_keeps_up() -> None:
    async def main() -> tuple[list[int], list[int]]:
        hub: LatestHub[int] = LatestHub()
        hub.bind(asyncio.get_running_loop())
        a, b = asyncio.create_task(_take(hub, 3)), asyncio.create_task(_take(hub, 3))
        await _until_subscribed(hub, 2)
        for i in range(3):
            hub.publish(i)
            await asyncio.sleep(0.01)
        return await a, await b

    assert asyncio.run(main()) == ([0, 1, 2], [0, 1, 2])


def test_a_slow_subscriber_skips_to_the_newest_item() -> None:
    async def main() -> list[int]:
        hub: LatestHub[int] = LatestHub()
        task = asyncio.create_task(_take(hub, 2))
        await _until_subscribed(hub, 1)
        for i in range(100):  # no await in between: the subscriber cannot run
            hub.publish(i)
        await asyncio.sleep(0.01)
        hub.publish(100)
        return await task

    assert asyncio.run(main()) == [99, 100]


def test_a_new_subscriber_starts_with_the_latest_item_and_leaving_unsubscribes() -> None:
    async def main() -> tuple[list[int], int]:
        hub: LatestHub[int] = LatestHub()
        hub.publish(7)
        got = await _take(hub, 1)
        await asyncio.sleep(0)
        return got, hub.subscribers

    assert asyncio.run(main()) == ([7], 0)


def test_publish_threadsafe_from_other_threads() -> None:
    async def main() -> list[int]:
        hub: LatestHub[int] = LatestHub()
        hub.bind(asyncio.get_running_loop())
        task = asyncio.create_task(_take(hub, 1))
        await _until_subscribed(hub, 1)
        t = threading.Thread(target=hub.publish_threadsafe, args=(5,))
        t.start()
        t.join()
        return await task

    assert asyncio.run(main()) == [5]


@pytest.mark.parametrize("bound", [False, True])
def test_publish_threadsafe_without_a_live_loop_is_a_no_op(bound: bool) -> None:
    hub: LatestHub[int] = LatestHub()
    if bound:
        loop = asyncio.new_event_loop()
        hub.bind(loop)
        loop.close()
    hub.publish_threadsafe(1)  # must not raise
    assert hub.latest is None
