"""The GCS's settings: one validated pydantic-settings model.

Loaded by `load_settings(path)`: defaults < configs/default.yaml (or the given YAML) < env vars
(`TAR_GCS_<SECTION>__<FIELD>`, e.g. `TAR_GCS_FLIGHT__MAX_HORIZONTAL_M_S=1.5`). Unsafe values are refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from mavudp.link import LinkError, parse_url
from server.flight.settings import FlightSettings
from server.pipeline.model_settings import ModelSettings
from server.pipeline.types import RedetectLevel


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class VisionSettings(Section):
    """Detection, tracking and re-detection."""

    redetect: RedetectLevel = RedetectLevel.AUTO
    tracker: str = Field(default="csrt", pattern=r"^(csrt|kcf|medianflow|mosse)$")
    proposals: str = "guided"
    tau_frames: int = Field(default=10, ge=1, le=10_000)
    memory_size: int = Field(default=32, ge=1, le=1024)
    # Detection's least similarity (acquisition from a template, `tar-gcs detect`). Block-9 DINO features
    # (pipeline/models.py): a picture of the object ~0.6 to it in a frame, other objects <= 0.4.
    similarity_threshold: float = Field(default=0.5, ge=-1.0, le=1.0)
    margin: float = Field(default=0.02, ge=0.0, le=1.0)
    tracker_max_side_px: int = Field(default=64, ge=16, le=4096)
    # Take the camera's own jumps out of the fast path's tracker (server/pipeline/egomotion.py).
    tracker_stabilise: bool = True
    # Probabilities that a box holds the target, calibrated per target against negatives from its own
    # frames (server/pipeline/calibration.py; the meaning of each: server/pipeline/policy.py TrackPolicy).
    loss_confidence: float = Field(default=0.5, gt=0.0, lt=1.0)
    accept_confidence: float = Field(default=0.9, gt=0.0, lt=1.0)
    floor_similarity: float = Field(default=0.3, ge=-1.0, le=1.0)
    loss_checks: int = Field(default=2, ge=1, le=100)
    # A passed check refits the tracked box to SAM's mask of its object (TrackPolicy.refit_box). Off until
    # the paper suite has run with it: it adds a SAM embedding to every check.
    refit_box: bool = False


LOOPBACK = ("127.0.0.1", "localhost", "::1")


class ServerSettings(Section):
    """The web server.

    host: the HTTP bind address (127.0.0.1: this machine only; 0.0.0.0 for an operator elsewhere).
    viser_host: the 3D view's bind address. viser has no token of its own, so it only ever binds a loopback
        address; the app relays it at /view3d behind the operator token (server/api/view3d.py).
    template_max_mpx: an uploaded or `--template` picture's header may declare at most this many megapixels
        (refused before decoding; server/pictures.py); 40 MP covers any camera's photo.
    max_video_clients: /ws/video connections at once (each is ~1 MB/s of sends on the API's event loop: 50
        of them slowed /api/status to a 221 ms p95); one more is refused with 1013.
    fast_path_priority: the fast path's threads (frame reader, tracker, setpoint stream and telemetry) run
        this much less nice than the GCS was started with, where the OS allows it (root, CAP_SYS_NICE or
        an RLIMIT_NICE; server/pipeline/priority.py): beside a browser that raises its own threads, at
        equal priority the tracker's 15 ms step waited up to 0.4 s for a core and the offboard watchdog
        stopped the follow (docs/benchmarks.md). 0: no change.
    fast_path_realtime: and they run real-time (SCHED_RR at this priority, 1..99) where the OS allows it
        (root, CAP_SYS_NICE or an RLIMIT_RTPRIO): nice ranks threads only within one login session, and a
        browser in its own session still delayed the tracker by up to 0.4 s (docs/benchmarks.md). 0: not.
    """

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    viser_host: str = "127.0.0.1"
    viser_port: int = Field(default=8081, ge=1, le=65535)
    token: str | None = None
    runs_dir: Path = Path("runs")
    template_max_mpx: float = Field(default=40.0, gt=0.0, le=100.0)
    max_video_clients: int = Field(default=8, ge=1, le=100)
    fast_path_priority: int = Field(default=10, ge=0, le=20)
    fast_path_realtime: int = Field(default=10, ge=0, le=99)

    @field_validator("viser_host")
    @classmethod
    def _loopback_only(cls, v: str) -> str:
        if v not in LOOPBACK:
            raise ValueError("the 3D view has no token: it binds only 127.0.0.1, localhost or ::1")
        return v


class ConnectionSettings(Section):
    """Where the drone is: video, MAVLink and (optionally) a ground-truth / mocap stream."""

    video_url: str = "rtsp://127.0.0.1:8554/live"
    # MAVSDK listens here: loopback by default (anyone who can send to it can pose as the vehicle); a
    # vehicle on the network needs its interface's address or udpin://0.0.0.0:14540, set per config.
    mavlink_url: str = "udpin://127.0.0.1:14540"
    truth_url: str | None = None
    connect_timeout_s: float = Field(default=10.0, gt=0.0, le=120.0)


class QgcSettings(Section):
    """The station as a MAVLink camera (server/mavcam): QGroundControl's click-to-track drives our tracker.

    enabled: run the camera component (a 1 Hz heartbeat, camera/video information, track point /
        rectangle / stop commands, tracking status streams).
    mavlink_url: where a ground station listens (QGC's UDP link: 14550); udpout sends there and answers
        whoever replies, udpin listens on that address instead.
    system_id: the vehicle's MAVLink system id (PX4's MAV_SYS_ID, 1 by default): QGC shows a camera as part
        of the vehicle whose system id it shares. The component id is MAV_COMP_ID_CAMERA (100).
    video_uri: the stream's address as the ground station must open it (None: connection.video_url, which
        is right when QGC runs on this machine).
    """

    enabled: bool = False
    mavlink_url: str = "udpout:127.0.0.1:14550"
    system_id: int = Field(default=1, ge=1, le=255)
    video_uri: str | None = None

    @field_validator("mavlink_url")
    @classmethod
    def _udp_url(cls, v: str) -> str:
        try:
            parse_url(v)
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        return v


class Settings(BaseSettings):
    """All settings of the GCS."""

    model_config = SettingsConfigDict(env_prefix="TAR_GCS_", env_nested_delimiter="__", extra="forbid")

    models: ModelSettings = Field(default_factory=ModelSettings)
    vision: VisionSettings = Field(default_factory=VisionSettings)
    flight: FlightSettings = Field(default_factory=FlightSettings)
    server: ServerSettings = Field(default_factory=ServerSettings)
    connection: ConnectionSettings = Field(default_factory=ConnectionSettings)
    qgc: QgcSettings = Field(default_factory=QgcSettings)


def load_settings(path: str | Path | None = None, **overrides: Any) -> Settings:
    """Load settings from a YAML file (optional), then env vars, then keyword overrides.

    Raises:
        ValueError: the file is unreadable or a value is invalid/unsafe (pydantic's message).
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            loaded = yaml.safe_load(p.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"cannot read settings file {p}: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ValueError(f"settings file {p} must hold a mapping")
        data.update(loaded)
    # Init kwargs win over env in pydantic-settings; merge by hand so env beats the file, overrides beat env.
    try:
        env_only = Settings()
        merged = _deep_merge(data, env_only.model_dump(exclude_defaults=True))
        return Settings(**_deep_merge(merged, overrides))
    except ValidationError as exc:  # pydantic's first line ("1 validation error for Settings") names no field
        source = f" (file {path} or TAR_GCS_* env)" if path is not None else ""
        raise ValueError(f"invalid settings{source}: {_first_error(exc)}") from None


def _first_error(exc: ValidationError) -> str:
    """`section.field: message` of the first error, and how many more there are."""
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
