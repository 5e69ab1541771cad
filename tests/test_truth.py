"""TruthReceiver over real UDP, fed by the simulator's own TruthPublisher and by bad senders."""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest

from mavudp.link import free_udp_port
from server.truth import TruthReceiver, parse_udp_url
from sim.truth import TruthPublisher


@pytest.mark.parametrize(
    ("url", "want"),
    [("udp://127.0.0.1:14600", ("127.0.0.1", 14600)), ("udp://localhost:9", ("localhost", 9))],
)
def test_parse_udp_url(url: str, want: tuple[str, int]) -> None:
    assert parse_udp_url(url) == want


@pytest.mark.parametrize("url", ["tcp://127.0.0.1:1", "udp://127.0.0.1", "127.0.0.1:14600", "udp://:5"])
def test_parse_udp_url_refuses_other_things(url: str) -> None:
    with pytest.raises(ValueError, match="udp://HOST:PORT"):
        parse_udp_url(url)


def _record(frame: int) -> dict[str, Any]:
    return {
        "t": frame / 30.0, "stamp": time.time(), "frame": frame,
        "drone": {"n": 0.1 * frame, "e": 0.0, "d": -5.0, "yaw_deg": 0.0},
        "target": {"n": 1.0, "e": 2.0, "d": 0.0, "yaw_deg": 0.0},
        "target_box": [10.0, 20.0, 30.0, 40.0], "visible": True,
    }  # fmt: skip


async def _receive(datagrams: list[bytes], records: list[dict[str, Any]]) -> tuple[TruthReceiver, list]:
    port = free_udp_port()
    seen: list[dict[str, Any]] = []
    rx = TruthReceiver(on_record=seen.append)
    await rx.start(f"udp://127.0.0.1:{port}")
    try:
        assert rx.age_s() is None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for d in datagrams:
                s.sendto(d, ("127.0.0.1", port))
        with TruthPublisher(None, ("127.0.0.1", port)) as pub:
            for rec in records:
                pub.publish(rec)
        for _ in range(300):  # up to 3 s
            if rx.count + rx.bad >= len(datagrams) + len(records):
                break
            await asyncio.sleep(0.01)
    finally:
        rx.close()
    return rx, seen


def test_records_from_the_simulators_publisher_arrive_and_bad_datagrams_are_counted() -> None:
    bad = [b"not json", b"[1, 2]", b'{"drone": {}}', b"\xff\xfe"]
    rx, seen = asyncio.run(_receive(bad, [_record(i) for i in range(5)]))
    assert rx.bad == len(bad)
    assert rx.count == 5
    assert [r["frame"] for r in seen] == [0, 1, 2, 3, 4]
    assert rx.latest is not None
    assert rx.latest["frame"] == 4
    age = rx.age_s()
    assert age is not None
    assert 0.0 <= age < 3.0


def test_a_busy_port_raises_oserror() -> None:
    async def main() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            rx = TruthReceiver()
            with pytest.raises(OSError, match=r"(?i)in use"):
                await rx.start(f"udp://127.0.0.1:{s.getsockname()[1]}")

    asyncio.run(main())
