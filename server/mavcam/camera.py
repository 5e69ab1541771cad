"""The GCS as a MAVLink camera (component MAV_COMP_ID_CAMERA of the vehicle's system): QGroundControl's
click-to-track (MAV_CMD_CAMERA_TRACK_POINT / _RECTANGLE / _STOP_TRACKING) drives our tracker, and the
tracked rectangle goes back in CAMERA_TRACKING_IMAGE_STATUS at the rate the ground station asks for.

Two threads: one receives and answers commands (a query goes through the same Mission.set_target as the
web page's), one sends the 1 Hz heartbeat and the status streams on a drift-free schedule. Neither blocks
the fast path; a ground station that is not there costs one datagram a second.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import common as mav

from mavudp.link import UdpLink
from server.flight.ground_target import GroundEstimate
from server.mavcam import info, protocol
from server.mavcam.protocol import Refusal, Track
from server.pipeline.types import Query, TrackState

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
# (the target's fresh ground estimate or None, the vehicle's global position (lat deg, lon deg, alt AMSL
# m) or None, its local NED position, m)
Ground = tuple[GroundEstimate | None, Vec3 | None, Vec3]

COMPONENT_ID = mav.MAV_COMP_ID_CAMERA
HEARTBEAT_S = 1.0


class CameraHost(Protocol):
    """What the camera needs from the GCS (server.mission_camera.MissionHost)."""

    def frame_size(self) -> tuple[int, int] | None: ...  # the live frame's (width, height), px
    def stream_fps(self) -> float: ...  # frames per second the GCS receives
    def track(self) -> TrackState | None: ...  # the latest frame's tracking state
    def take(self, query: Query | None) -> Refusal | None: ...  # a query (None: clear); why not, or None
    def ground(self) -> Ground: ...  # the target's fresh ground estimate, where the vehicle is


class MavlinkCamera:
    """The camera component.

    Args:
        url: udpout:HOST:PORT (where a ground station listens) or udpin:HOST:PORT.
        system_id: the vehicle's MAVLink system id.
        host: the GCS side.
        describe: the camera's self-description (called per request: the video's address, the geo flag).
    """

    def __init__(
        self, url: str, system_id: int, host: CameraHost, describe: Callable[[], info.CameraDescription]
    ) -> None:
        self.link = UdpLink(url, sysid=system_id, compid=COMPONENT_ID, peer_only=True)
        self.system_id = system_id
        self.host = host
        self.describe = describe
        self.mode = mav.CAMERA_TRACKING_MODE_RECTANGLE  # a target chosen in our page is a rectangle
        self._intervals: dict[int, float] = {}  # streamed message id -> period, s
        self._due: dict[int, float] = {}  # streamed message id -> next send, time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._t0 = time.monotonic()
        self._threads = [
            threading.Thread(target=self._receive_loop, name="mavcam-rx", daemon=True),
            threading.Thread(target=self._send_loop, name="mavcam-tx", daemon=True),
        ]
        self._text_id = 0

    def start(self) -> MavlinkCamera:
        for t in self._threads:
            t.start()
        log.info("MAVLink camera %d/%d on %s", self.system_id, COMPONENT_ID, self.link.url)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(2.0)
        self.link.close()

    def intervals(self) -> dict[int, float]:
        """The streams asked for: message id -> period, s."""
        with self._lock:
            return dict(self._intervals)

    # ------------------------------------------------------------------ sending
    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _send(self, msg: mav.MAVLink_message) -> None:
        self.link.send(msg)

    def _message(self, msg_id: int) -> mav.MAVLink_message | None:
        size = self.host.frame_size()
        if msg_id == protocol.MSG_CAMERA_INFORMATION:
            return info.camera_information(self.describe(), size, self._boot_ms())
        if msg_id == protocol.MSG_VIDEO_STREAM_INFORMATION:
            return info.video_stream_information(self.describe(), size, self.host.stream_fps())
        if msg_id == protocol.MSG_CAMERA_SETTINGS:
            return info.camera_settings(self._boot_ms())
        if msg_id == protocol.MSG_IMAGE_STATUS:
            return protocol.image_status(self.host.track(), self.mode, size)
        if msg_id == protocol.MSG_GEO_STATUS and self.describe().geo:
            return info.geo_status(protocol.tracking_status(self.host.track()), *self.host.ground())
        return None

    def _send_loop(self) -> None:
        next_beat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                self._send(info.heartbeat())
                next_beat += HEARTBEAT_S * max(1, int((now - next_beat) / HEARTBEAT_S) + 1)
            with self._lock:
                due = [m for m, t in self._due.items() if t <= now]
                # drift-free: the next send is one period after this one was due; one that a stall
                # made late is skipped, not sent in a burst
                for m in due:
                    nxt = self._due[m] + self._intervals[m]
                    self._due[m] = nxt if nxt > now else now + self._intervals[m]
                wake = min([next_beat, *self._due.values()])
            for m in due:
                try:
                    msg = self._message(m)
                    if msg is not None:
                        self._send(msg)
                except Exception:  # a status that cannot be built or packed must not stop the heartbeat
                    log.exception("MAVLink camera: message %d failed", m)
            self._wake.wait(max(0.0, wake - time.monotonic()))
            self._wake.clear()

    # ------------------------------------------------------------------ receiving
    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            for msg in self.link.receive():
                if msg.get_type() != "COMMAND_LONG":
                    continue
                acked: list[bool] = []
                try:
                    self._on_command(msg, acked)
                except Exception:  # one command that breaks something never stops the camera
                    log.exception("MAVLink camera: command %d failed", msg.command)
                    if not acked:
                        self._ack(msg, mav.MAV_RESULT_FAILED, int(protocol.Reason.INTERNAL))

    def _for_us(self, msg: mav.MAVLink_command_long_message) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, COMPONENT_ID)

    def _on_command(self, msg: mav.MAVLink_command_long_message, acked: list[bool]) -> None:
        """Answer one command (`acked` gets an entry once its COMMAND_ACK is sent)."""
        if not self._for_us(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        action = protocol.decode(msg.command, params, self.host.frame_size(), self.describe().geo)
        quiet = (protocol.Reason.UNSUPPORTED, protocol.Reason.UNKNOWN_MESSAGE)  # not worth an operator's eye
        if (
            isinstance(action, Refusal)
            and action.reason is protocol.Reason.UNSUPPORTED
            and not msg.target_component
        ):
            return  # a broadcast command for another component (the autopilot's): not ours to answer
        if isinstance(action, Track | protocol.StopTracking):
            refused = self.host.take(action.query if isinstance(action, Track) else None)
            if refused is None and isinstance(action, Track):
                self.mode = action.mode
            action = refused or action
        if isinstance(action, Refusal):
            self._ack(msg, action.result, int(action.reason))
            acked.append(True)
            if action.reason not in quiet:
                self._say(action.text)
            log.info("camera command %d refused: %s", msg.command, action.text)
            return
        self._ack(msg, mav.MAV_RESULT_ACCEPTED, 0)
        acked.append(True)
        if isinstance(action, protocol.SendMessage):
            out = self._message(action.msg_id)
            if out is not None:
                self._send(out)
        elif isinstance(action, protocol.SetInterval):
            self._set_interval(action)
        elif isinstance(action, Track | protocol.StopTracking):
            self._wake.set()  # the status streams show the new state at their next tick

    def _say(self, text: str) -> None:
        """STATUSTEXT (a warning): one message with id 0, or 50-byte chunks of one id as MAVLink 2 splits a
        longer text (ended by a shorter or an empty chunk)."""
        raw = text.encode()
        if len(raw) <= 50:
            self._send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, raw, 0, 0))
            return
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        for seq, chunk in enumerate(chunks):
            self._send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, chunk, self._text_id, seq))

    def _set_interval(self, action: protocol.SetInterval) -> None:
        with self._lock:
            if action.interval_s is None:
                self._intervals.pop(action.msg_id, None)
                self._due.pop(action.msg_id, None)
            else:
                self._intervals[action.msg_id] = action.interval_s
                self._due[action.msg_id] = time.monotonic()
        self._wake.set()

    def _ack(self, msg: mav.MAVLink_command_long_message, result: int, param2: int) -> None:
        self._send(
            mav.MAVLink_command_ack_message(
                msg.command, result, 0, param2, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
