"""MissionLike: what the headless flights use of a mission (server.mission.Mission implements it).

The flight steps (server.experiments.runner: wait_ready, take_off, give_query, follow, land, approach) and
the eval suite's cases (server.experiments.suite) drive a started Mission through these members only; the
API's view of it is server.api.deps.MissionControl.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from pathlib import Path

    from server.flight.offboard import OffboardSession
    from server.flight.vehicle import Vehicle
    from server.mission_state import RunTracker
    from server.pipeline.types import Query
    from server.settings import Settings
    from server.truth import TruthReceiver
    from server.vision_loop import VisionLoop, VisionOutput


class MissionLike(Protocol):
    """The mission's parts and actions the flight steps use (read-only here; their meaning: Mission)."""

    @property
    def settings(self) -> Settings: ...
    @property
    def perception(self) -> str: ...  # "pipeline" or "oracle"
    @property
    def runs_dir(self) -> Path: ...
    @property
    def vehicle(self) -> Vehicle: ...
    @property
    def offboard(self) -> OffboardSession: ...
    @property
    def vision(self) -> VisionLoop: ...
    @property
    def truth(self) -> TruthReceiver: ...
    @property
    def run(self) -> RunTracker: ...  # the open run's recorder
    @property
    def latest(self) -> VisionOutput | None: ...  # the newest processed frame

    def snapshot(self) -> dict[str, Any]: ...
    async def flight(self, action: str) -> dict[str, Any]: ...
    async def set_target(self, query: Query, frame: int | None = None) -> None: ...
