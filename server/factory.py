"""Build the long-lived parts from settings (one place, used by the mission, the CLI and the server)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from server.flight.geofence import Geofence
from server.flight.offboard import FlightEvent, Limits, OffboardSession
from server.flight.servo import Servo
from server.flight.vehicle import Vehicle
from server.pipeline.detect import Detector, load_detector
from server.pipeline.policy import TrackPolicy
from server.pipeline.session import TrackSession
from server.pipeline.source import FrameSource, open_source
from server.settings import Settings

if TYPE_CHECKING:
    from server.pipeline.detector_like import DetectorLike
    from server.pipeline.model_process import ModelProcess


def build_track_session(
    settings: Settings, detector: DetectorLike | ModelProcess | None = None
) -> TrackSession:
    """A TrackSession on the real models: `detector` when given, else loaded in their own process
    (`models.process`) or here. Raises ModelError."""
    built = detector is None  # a model process built here is the session's to close
    if detector is None and settings.models.process:
        from server.pipeline.model_process import ModelProcess

        detector = ModelProcess(settings)
    elif detector is None:
        detector = build_detector(settings)
    v = settings.vision
    try:
        return TrackSession(
            detector,
            redetect=v.redetect,
            tracker=v.tracker,
            policy=TrackPolicy.from_settings(v),
            memory_size=v.memory_size,
            max_side_px=v.tracker_max_side_px,
            stabilise=v.tracker_stabilise,
            worker_nice=settings.models.nice,
        )
    except BaseException:
        close = getattr(detector, "close", None)
        if built and callable(close):  # a model process built here would outlive the refused session
            close()
        raise


def build_detector(settings: Settings) -> Detector:
    """A Detector on the real models named by `settings` (models section), with the vision section's
    detection parameters. Raises ModelError (a missing or corrupt model file; the message names the fix)."""
    v = settings.vision
    return load_detector(
        settings.models, proposals=v.proposals, threshold=v.similarity_threshold, margin=v.margin
    )


def build_source(settings: Settings) -> FrameSource:
    """The live video source named by settings.connection.video_url (RTSP, camera index or file)."""
    return open_source(settings.connection.video_url, paced=True)


def build_servo(settings: Settings, fs_hz: float = 30.0) -> Servo:
    f = settings.flight
    return Servo(
        mode=f.servo_mode,  # type: ignore[arg-type]
        k_x=f.servo_k_x,
        k_y=f.servo_k_y,
        k_z=f.servo_k_z,
        yaw_k=f.servo_yaw_k,
        deadband=f.servo_deadband,
        filter_preset=f.servo_filter,
        fs_hz=fs_hz,
        camera_pitch_deg=f.camera_pitch_deg,
        camera_hfov_deg=f.camera_hfov_deg,
        max_horizontal_m_s=f.max_horizontal_m_s,
        max_vertical_m_s=f.max_vertical_m_s,
        max_yawspeed_deg_s=f.max_yawspeed_deg_s,
    )


def build_geofence(settings: Settings) -> Geofence:
    """A cylinder around the local NED origin (PX4 sets it at home)."""
    f = settings.flight
    return Geofence(
        radius_m=f.geofence_radius_m,
        min_alt_m=f.min_alt_m,
        max_alt_m=f.max_alt_m,
        margin_m=f.geofence_margin_m,
    )


def build_offboard(
    vehicle: Vehicle, settings: Settings, *, on_event: Callable[[FlightEvent], None] | None = None
) -> OffboardSession:
    f = settings.flight
    return OffboardSession(
        vehicle,
        Limits.from_settings(f),
        geofence=build_geofence(settings),
        rate_hz=f.setpoint_rate_hz,
        stale_after_s=f.stale_after_s,
        hold_after_s=f.hold_after_s,
        on_event=on_event,
    )
