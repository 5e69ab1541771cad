"""Read-only status (no token needed): vehicle, track, stream."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import MissionDep
from server.api.status_model import StatusResponse

router = APIRouter(tags=["status"])


@router.get("/api/status", response_model=StatusResponse)
async def get_status(mission: MissionDep) -> dict[str, Any]:
    """The latest state snapshot: `vehicle`, `track`, `stream`, `offboard`, `viser_url` ..."""
    return mission.snapshot()
