"""The MAVLink camera protocol's tracking part, as pure functions: commands -> actions, state -> messages.

Coordinates on the wire are normalised image coordinates (0..1, x right from the left edge, y down from the
top edge; MAVLink's CAMERA_TRACKING_* definitions). In the GCS they are pixels of the live frame (XYXY, x
right, y down). Nothing here touches a socket (server.mavcam.camera does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import common as mav

from server.pipeline.types import Box, Click, Query, TrackState, TrackStatus

MSG_CAMERA_INFORMATION = mav.MAVLINK_MSG_ID_CAMERA_INFORMATION
MSG_CAMERA_SETTINGS = mav.MAVLINK_MSG_ID_CAMERA_SETTINGS
MSG_VIDEO_STREAM_INFORMATION = mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION
MSG_IMAGE_STATUS = mav.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS
MSG_GEO_STATUS = mav.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS
# the messages SET_MESSAGE_INTERVAL may start (the geo status only from a camera that estimates ground
# positions: CameraDescription.geo)
STREAMED = (MSG_IMAGE_STATUS, MSG_GEO_STATUS)
STREAM_ID = 1  # our one video stream
DEFAULT_STATUS_HZ = 10.0  # an interval of 0 asks for "the default rate"
MAX_STATUS_HZ = 50.0  # one message per frame at most (the camera's 30 fps, with room)
NAN = float("nan")


class Reason(IntEnum):
    """Why a command was refused: COMMAND_ACK.result_param2 (our own codes; a STATUSTEXT says it in words)."""

    NONE = 0
    NOT_FINITE = 1  # a parameter is NaN or infinite
    OUT_OF_RANGE = 2  # a coordinate outside 0..1, an empty rectangle, a rate we do not stream at
    NO_VIDEO = 3  # no frame yet: a point or rectangle needs the live picture
    NOT_READY = 4  # the GCS could not take the query now (models loading or failed)
    UNKNOWN_MESSAGE = 5  # a message or stream we do not provide
    UNSUPPORTED = 6  # a command this camera does not implement
    INTERNAL = 7  # the GCS failed on it (its log says why)


@dataclass(frozen=True)
class Refusal:
    """A command refused: the ACK's result (a MAV_RESULT) with a reason code and its words."""

    result: int
    reason: Reason
    text: str


@dataclass(frozen=True)
class Track:
    """Start tracking `query` (a Click for TRACK_POINT, a Box for TRACK_RECTANGLE) in mode `mode`."""

    query: Query
    mode: int  # CAMERA_TRACKING_MODE_POINT or _RECTANGLE


@dataclass(frozen=True)
class StopTracking:
    """Forget the target (MAV_CMD_CAMERA_STOP_TRACKING)."""


@dataclass(frozen=True)
class SendMessage:
    """Answer with one message (MAV_CMD_REQUEST_MESSAGE and the legacy REQUEST_* commands)."""

    msg_id: int


@dataclass(frozen=True)
class SetInterval:
    """Stream message `msg_id` every `interval_s` seconds (None: stop it)."""

    msg_id: int
    interval_s: float | None


Action = Track | StopTracking | SendMessage | SetInterval
LEGACY_REQUESTS = {
    mav.MAV_CMD_REQUEST_CAMERA_INFORMATION: MSG_CAMERA_INFORMATION,
    mav.MAV_CMD_REQUEST_CAMERA_SETTINGS: MSG_CAMERA_SETTINGS,
    mav.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION: MSG_VIDEO_STREAM_INFORMATION,
}


def _denied(reason: Reason, text: str) -> Refusal:
    return Refusal(mav.MAV_RESULT_DENIED, reason, text)


def _no_video(what: str) -> Refusal:
    return Refusal(mav.MAV_RESULT_TEMPORARILY_REJECTED, Reason.NO_VIDEO, f"{what}: no video frame yet")


def _unit(values: list[float], what: str) -> Refusal | None:
    """Why normalised coordinates cannot be used, or None."""
    if not all(math.isfinite(v) for v in values):
        return _denied(Reason.NOT_FINITE, f"{what}: a coordinate is not a finite number")
    if not all(0.0 <= v <= 1.0 for v in values):
        return _denied(Reason.OUT_OF_RANGE, f"{what}: coordinates must be normalised to 0..1")
    return None


def decode(
    command: int, params: list[float], frame_size: tuple[int, int] | None, geo: bool = False
) -> Action | Refusal:
    """One COMMAND_LONG (its id and params 1-7) -> what to do, or why not.

    frame_size: the live frame's (width, height) in pixels, None before the first frame.
    geo: whether CAMERA_TRACKING_GEO_STATUS is provided (a ground estimate of the target).
    """
    streamed = STREAMED if geo else (MSG_IMAGE_STATUS,)
    if command == mav.MAV_CMD_CAMERA_TRACK_POINT:
        return _track_point(params[:3], frame_size)
    if command == mav.MAV_CMD_CAMERA_TRACK_RECTANGLE:
        return _track_rectangle(params[:4], frame_size)
    if command == mav.MAV_CMD_CAMERA_STOP_TRACKING:
        return StopTracking()
    if command == mav.MAV_CMD_REQUEST_MESSAGE:
        return _request(params[0], params[1], streamed)
    if command in LEGACY_REQUESTS:
        return SendMessage(LEGACY_REQUESTS[command])
    if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
        return _interval(params[0], params[1], streamed)
    return Refusal(mav.MAV_RESULT_UNSUPPORTED, Reason.UNSUPPORTED, f"command {command} is not supported")


def _track_point(p: list[float], frame_size: tuple[int, int] | None) -> Track | Refusal:
    """params x, y (normalised), radius (normalised to the width): a click on the object under the point.
    The radius is not used: the click's mask is the object's extent."""
    bad = _unit(p[:2], "track point")
    if bad is not None:
        return bad
    if frame_size is None:
        return _no_video("track point")
    w, h = frame_size
    return Track(Click(min(p[0] * w, w - 1.0), min(p[1] * h, h - 1.0)), mav.CAMERA_TRACKING_MODE_POINT)


def _track_rectangle(p: list[float], frame_size: tuple[int, int] | None) -> Track | Refusal:
    """params top-left x, y and bottom-right x, y, normalised (a drag in any direction: corners sorted)."""
    bad = _unit(p, "track rectangle")
    if bad is not None:
        return bad
    if frame_size is None:
        return _no_video("track rectangle")
    w, h = frame_size
    x0, x1 = sorted((p[0] * w, p[2] * w))
    y0, y1 = sorted((p[1] * h, p[3] * h))
    if x1 - x0 < 2.0 or y1 - y0 < 2.0:  # Box.validate's smallest box
        return _denied(Reason.OUT_OF_RANGE, "track rectangle: the rectangle is empty (under 2 px a side)")
    return Track(Box(x0, y0, x1, y1), mav.CAMERA_TRACKING_MODE_RECTANGLE)


def _request(msg: float, stream: float, streamed: tuple[int, ...]) -> SendMessage | Refusal:
    provided = (MSG_CAMERA_INFORMATION, MSG_CAMERA_SETTINGS, MSG_VIDEO_STREAM_INFORMATION, *streamed)
    if not math.isfinite(msg) or int(msg) not in provided:
        return _denied(Reason.UNKNOWN_MESSAGE, f"request message: message {msg:g} is not provided here")
    video = int(msg) == MSG_VIDEO_STREAM_INFORMATION
    if video and math.isfinite(stream) and int(stream) not in (0, STREAM_ID):
        return _denied(Reason.UNKNOWN_MESSAGE, f"request message: no video stream {stream:g}")
    return SendMessage(int(msg))


def _interval(msg: float, interval_us: float, streamed: tuple[int, ...]) -> SetInterval | Refusal:
    """MAVLink's meaning: interval in microseconds, -1 stops the stream, 0 asks for the default rate."""
    if not math.isfinite(msg) or int(msg) not in streamed:
        return _denied(Reason.UNKNOWN_MESSAGE, f"set message interval: message {msg:g} is not streamed")
    if not math.isfinite(interval_us):
        return _denied(Reason.NOT_FINITE, "set message interval: the interval is not a finite number")
    if interval_us == -1:
        return SetInterval(int(msg), None)
    if interval_us == 0:
        return SetInterval(int(msg), 1.0 / DEFAULT_STATUS_HZ)
    if interval_us < 1e6 / MAX_STATUS_HZ:
        return _denied(Reason.OUT_OF_RANGE, f"message interval: at most {MAX_STATUS_HZ:g} Hz (-1 stops)")
    return SetInterval(int(msg), interval_us * 1e-6)


def tracking_status(track: TrackState | None) -> int:
    """CAMERA_TRACKING_STATUS_FLAGS: ACTIVE while a box is tracked, ERROR while the target is lost or being
    re-detected, IDLE without a target (or while a query has no box yet)."""
    if track is None or track.state is TrackStatus.IDLE:
        return mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    if track.state in (TrackStatus.LOST, TrackStatus.REDETECTING):
        return mav.CAMERA_TRACKING_STATUS_FLAGS_ERROR
    if track.box is None:
        return mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    return mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE


def image_status(
    track: TrackState | None, mode: int, frame_size: tuple[int, int] | None
) -> mav.MAVLink_camera_tracking_image_status_message:
    """CAMERA_TRACKING_IMAGE_STATUS for the latest frame: the tracked box normalised (point = its centre,
    radius = half its larger side over the width), NaN where there is no box."""
    status = tracking_status(track)
    box = track.box if track is not None and status == mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE else None
    if box is None or frame_size is None:
        vals = [NAN] * 7
    else:
        w, h = frame_size
        cx, cy = (box.x0 + box.x1) / 2.0, (box.y0 + box.y1) / 2.0
        radius = max(box.width, box.height) / 2.0 / w
        vals = [cx / w, cy / h, radius, box.x0 / w, box.y0 / h, box.x1 / w, box.y1 / h]
    shown = mode if status != mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE else mav.CAMERA_TRACKING_MODE_NONE
    return mav.MAVLink_camera_tracking_image_status_message(
        status, shown, mav.CAMERA_TRACKING_TARGET_DATA_IN_STATUS, *vals, 0
    )
