"""Ground-truth / mocap receiver: JSON datagrams over UDP (the simulator's truth stream, or a mocap bridge).

Each datagram is one JSON object with at least `t`, `drone` {n, e, d, yaw_deg}, `target` {n, e, d},
`target_box` ([x0, y0, x1, y1] or null) and `visible` (the simulator's truth record). The URL is
`udp://HOST:PORT` (the GCS listens there).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import urlparse

log = logging.getLogger(__name__)


def parse_udp_url(url: str) -> tuple[str, int]:
    """'udp://127.0.0.1:14600' -> ('127.0.0.1', 14600). Raises ValueError on anything else."""
    u = urlparse(url)
    if u.scheme != "udp" or not u.hostname or not u.port:
        raise ValueError(f"truth URL must look like udp://HOST:PORT, not {url!r}")
    return u.hostname, u.port


class TruthReceiver(asyncio.DatagramProtocol):
    """Keeps the newest valid truth record; bad datagrams are counted and dropped."""

    def __init__(self, on_record: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.latest: dict[str, Any] | None = None
        self.received_monotonic = 0.0
        self.count = 0
        self.bad = 0
        self._on_record = on_record
        self._transport: asyncio.DatagramTransport | None = None

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            rec = json.loads(data)
            if not isinstance(rec, dict) or "drone" not in rec or "target" not in rec:
                raise ValueError("not a truth record")
        except ValueError:
            self.bad += 1
            return
        self.latest, self.received_monotonic = rec, time.monotonic()
        self.count += 1
        if self._on_record is not None:
            self._on_record(rec)

    def age_s(self) -> float | None:
        return None if not self.count else time.monotonic() - self.received_monotonic

    async def start(self, url: str) -> None:
        host, port = parse_udp_url(url)
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(host, port))
        self._transport = transport

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
