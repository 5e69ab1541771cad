"""The schema of GET /api/status (and of every /ws/state message): what server.mission_state.snapshot
returns, section by section. Frames: NED metres (north, east, down) and m/s; boxes XYXY pixels of the
video frame; times in seconds unless a name says otherwise.

Every model forbids keys it does not name. A key the snapshot gains or loses without this schema fails
the tests (tests/api/test_status_model.py), so the OpenAPI document stays what the station sends.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class VehicleStatus(_Section):
    connected: bool
    armed: bool
    flight_mode: str
    in_air: bool
    position_ned: list[float]
    velocity_ned_m_s: list[float]
    yaw_deg: float
    relative_alt_m: float
    battery: float | None
    gps_fix: str
    gps_satellites: int
    health_ok: bool
    local_position_ok: bool
    error: str | None


class TrackStatusModel(_Section):
    state: str  # server.pipeline.types.TrackStatus value
    box: list[float] | None
    score: float | None  # calibrated probability that the box holds the target
    frame: int | None
    phase: str | None  # server.pipeline.policy.Phase value
    phase_s: float | None
    settings: dict[str, Any] | None  # the vision settings the running session uses
    redetections: int
    outline: list[list[int]] | None
    latency_ms: dict[str, float]
    error: str | None
    models_ready: bool


class StreamStatus(_Section):
    connected: bool
    stale: bool
    fps: float
    latency_ms: float
    dropped: int
    reconnects: int
    age_s: float | None
    error: str | None
    width: int | None
    height: int | None


class Command(_Section):
    """The last velocity command, body frame (forward, right, down; m/s) and yaw rate (deg/s)."""

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yawspeed_deg_s: float


class OffboardStatus(_Section):
    engaged: bool
    state: str
    reason: str | None
    perception: str
    stale: bool  # engaged, but the target data is older than flight.stale_after_s: zero velocity is sent
    data_age_s: float | None  # while engaged: seconds since the newest target data's frame
    command: Command


class TruthStatus(_Section):
    """The simulator's (or mocap's) truth: drone and target NED, whether and where the target is seen."""

    drone: list[float]
    target: list[float]
    visible: bool | None
    target_box: list[float] | None


class GroundStatus(_Section):
    """The target's estimated ground position (NED m), velocity (m/s) and 1-sigma position error."""

    n: float
    e: float
    vn: float
    ve: float
    sigma_m: float
    age_s: float
    error_m: float | None = None  # against the truth's target, when there is one


class RunStatus(_Section):
    id: str | None
    recording: bool


class StatusResponse(_Section):
    t: float  # wall clock, s since the epoch
    vehicle: VehicleStatus
    track: TrackStatusModel
    stream: StreamStatus
    offboard: OffboardStatus
    truth: TruthStatus | None
    target_ground: GroundStatus | None
    dtw: dict[str, float] | None
    run: RunStatus
    viser_url: str | None
    events: list[dict[str, Any]]
