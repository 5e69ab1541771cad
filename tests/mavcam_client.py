"""A QGroundControl-like MAVLink client for the camera component's tests: it listens where a ground station
listens, discovers the camera by its heartbeat and talks to it with COMMAND_LONG."""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mav

from mavudp.link import UdpLink, free_udp_port

GCS_SYSID, GCS_COMPID = 255, mav.MAV_COMP_ID_MISSIONPLANNER


class GroundStation:
    """Listens on udpin:127.0.0.1:`port` (a free port by default); `url` is what the camera sends to."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_udp_port()
        self.link = UdpLink(f"udpin:127.0.0.1:{self.port}", sysid=GCS_SYSID, compid=GCS_COMPID)
        self.seen: list[tuple[float, Any]] = []  # (time.monotonic(), message) of everything received
        self.camera: tuple[int, int] | None = None
        self._inbox: queue.Queue[Any] = queue.Queue()
        self._stop = threading.Event()
        self._rx = threading.Thread(target=self._receive, daemon=True)  # stamps arrivals while tests wait
        self._rx.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            for msg in self.link.receive():
                self.seen.append((time.monotonic(), msg))
                self._inbox.put(msg)

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def close(self) -> None:
        self._stop.set()
        self._rx.join(1.0)
        self.link.close()

    def pump(self, until: Callable[[Any], bool], timeout_s: float) -> Any | None:
        """Take messages received since the last call until one satisfies `until` (returned) or the time
        is up (None)."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                msg = self._inbox.get(timeout=left)
            except queue.Empty:
                return None
            if until(msg):
                return msg
        return None

    def drain(self) -> None:
        """Forget what was received and not yet taken."""
        while not self._inbox.empty():
            self._inbox.get_nowait()

    def discover(self, timeout_s: float = 5.0) -> tuple[int, int]:
        """(system, component) of the first camera heartbeat."""
        hb = self.pump(lambda m: m.get_type() == "HEARTBEAT" and m.type == mav.MAV_TYPE_CAMERA, timeout_s)
        assert hb is not None, "no camera heartbeat"
        self.camera = (hb.get_srcSystem(), hb.get_srcComponent())
        return self.camera

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> Any:
        """Send COMMAND_LONG to the camera; its COMMAND_ACK (asserted to come)."""
        assert self.camera is not None, "discover() first"
        p = [*params, *([0.0] * (7 - len(params)))]
        self.drain()
        self.link.send(mav.MAVLink_command_long_message(*self.camera, cmd, 0, *p))
        ack = self.pump(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout_s)
        assert ack is not None, f"no COMMAND_ACK for command {cmd}"
        return ack

    def request(self, msg_id: int, *extra: float) -> tuple[Any, Any | None]:
        """MAV_CMD_REQUEST_MESSAGE: (its ack, the message or None)."""
        ack = self.command(mav.MAV_CMD_REQUEST_MESSAGE, msg_id, *extra)
        got = self.pump(lambda m: m.get_msgId() == msg_id, 2.0) if ack.result == 0 else None
        return ack, got

    def status_times(self, since: float) -> list[float]:
        """Arrival times of CAMERA_TRACKING_IMAGE_STATUS after `since` (time.monotonic())."""
        return [t for t, m in self.seen if t >= since and m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"]


def status_box(msg: Any, size: tuple[int, int]) -> list[float] | None:
    """The rectangle of a CAMERA_TRACKING_IMAGE_STATUS in pixels of a `size` frame, None when NaN."""
    vals = [msg.rec_top_x, msg.rec_top_y, msg.rec_bottom_x, msg.rec_bottom_y]
    if any(math.isnan(v) for v in vals):
        return None
    w, h = size
    return [vals[0] * w, vals[1] * h, vals[2] * w, vals[3] * h]
