"""The camera's self-description: HEARTBEAT, CAMERA_INFORMATION, VIDEO_STREAM_INFORMATION, CAMERA_SETTINGS,
and CAMERA_TRACKING_GEO_STATUS from the target's ground estimate."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from server.flight.ground_target import GroundEstimate
from server.mavcam.protocol import NAN, STREAM_ID

FLAGS = (
    mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
    | mav.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
    | mav.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
)
EARTH_RADIUS_M = 6_378_137.0  # WGS-84 equatorial radius: the flat-earth offset from home


@dataclass(frozen=True)
class CameraDescription:
    """What the camera says about itself.

    Attributes:
        video_uri: the RTSP address a ground station opens.
        hfov_deg: horizontal field of view, degrees.
        geo: whether CAMERA_TRACKING_GEO_STATUS is provided (the target's ground position).
    """

    video_uri: str
    hfov_deg: float
    geo: bool = False


def _text(s: str, n: int) -> bytes:
    return s.encode()[:n]


def heartbeat() -> mav.MAVLink_heartbeat_message:
    """A camera's heartbeat (MAV_TYPE_CAMERA, no autopilot)."""
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_CAMERA, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
    )


def camera_information(
    d: CameraDescription, frame_size: tuple[int, int] | None, boot_ms: int
) -> mav.MAVLink_camera_information_message:
    """CAMERA_INFORMATION: tracking by point and rectangle, one video stream (resolution 0 before a frame)."""
    w, h = frame_size or (0, 0)
    flags = FLAGS | (mav.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS if d.geo else 0)
    return mav.MAVLink_camera_information_message(
        boot_ms, list(_text("TAR", 32).ljust(32, b"\0")), list(_text("TAR GCS tracker", 32).ljust(32, b"\0")),
        0, NAN, NAN, NAN, w, h, 0, flags, 0, b"", 0, 0,
    )  # fmt: skip


def video_stream_information(
    d: CameraDescription, frame_size: tuple[int, int] | None, fps: float
) -> mav.MAVLink_video_stream_information_message:
    """VIDEO_STREAM_INFORMATION of our one RTSP stream (bitrate unknown: 0)."""
    w, h = frame_size or (0, 0)
    return mav.MAVLink_video_stream_information_message(
        STREAM_ID, 1, mav.VIDEO_STREAM_TYPE_RTSP, mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING, float(fps), w, h,
        0, 0, round(d.hfov_deg), _text("tar", 32), _text(d.video_uri, 160), mav.VIDEO_STREAM_ENCODING_H264, 0,
    )  # fmt: skip


def camera_settings(boot_ms: int) -> mav.MAVLink_camera_settings_message:
    """CAMERA_SETTINGS: video mode, no zoom or focus control."""
    return mav.MAVLink_camera_settings_message(boot_ms, mav.CAMERA_MODE_VIDEO, NAN, NAN, 0)


def offset_lat_lon(lat_deg: float, lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude (degrees) of a point north_m / east_m from (lat_deg, lon_deg): flat earth,
    good to centimetres over the few hundred metres a follow covers."""
    dlat = math.degrees(north_m / EARTH_RADIUS_M)
    dlon = math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg))))
    return lat_deg + dlat, lon_deg + dlon


def geo_status(
    status: int, est: GroundEstimate | None, drone_global: tuple[float, float, float] | None,
    drone_ned: tuple[float, float, float],
) -> mav.MAVLink_camera_tracking_geo_status_message:  # fmt: skip
    """CAMERA_TRACKING_GEO_STATUS from the target's ground estimate (local NED m) placed from the vehicle's
    own global position `drone_global` (lat deg, lon deg, alt AMSL m) at its local position `drone_ned`, so
    that it holds whatever the local frame's origin (home, or the autopilot's EKF origin). The target stands
    on the flat ground at the local origin's level (down = 0), velocity down 0; dist is from the camera to
    the target, m; hdg is the course of the estimated velocity, radians from north, NaN while the speed
    does not stand out of its noise; vel_acc and hdg_acc are their 1-sigma uncertainties. Without an
    estimate or a global position the status is `status` with no position (0, NaN); tracked but not placed
    is an error."""
    active = mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    placed = None
    if est is not None and drone_global is not None and status == active:
        lat, lon = offset_lat_lon(drone_global[0], drone_global[1], est.north_m - drone_ned[0],
                                  est.east_m - drone_ned[1])  # fmt: skip
        if math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0:
            placed = (lat, (lon + 180.0) % 360.0 - 180.0)
    if placed is None or est is None or drone_global is None:
        shown = mav.CAMERA_TRACKING_STATUS_FLAGS_ERROR if status == active else status
        return mav.MAVLink_camera_tracking_geo_status_message(shown, 0, 0, *[NAN] * 10, 0)
    # a course only where the speed stands out of its own noise (2 sigma); its accuracy, the angle that
    # noise subtends at that speed
    speed = math.hypot(est.vn_mps, est.ve_mps)
    moving = math.isfinite(est.sigma_v_mps) and speed > 2.0 * est.sigma_v_mps
    hdg = math.atan2(est.ve_mps, est.vn_mps) % (2 * math.pi) if moving else NAN
    hdg_acc = math.atan2(est.sigma_v_mps, speed) if moving else NAN
    dist = math.dist((est.north_m, est.east_m, 0.0), drone_ned)
    ground_alt = drone_global[2] + drone_ned[2]  # the vehicle's altitude less its height above the origin
    return mav.MAVLink_camera_tracking_geo_status_message(
        status, round(placed[0] * 1e7), round(placed[1] * 1e7), ground_alt, est.sigma_m, NAN, est.vn_mps,
        est.ve_mps, 0.0, est.sigma_v_mps if math.isfinite(est.sigma_v_mps) else NAN, dist, hdg, hdg_acc, 0,
    )  # fmt: skip
