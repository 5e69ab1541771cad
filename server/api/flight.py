"""Flight commands. `hold` is STOP: it leaves offboard and holds position, always accepted."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, status

from server.api.deps import Authorized, MissionDep
from server.api.errors import responses
from server.api.schemas import ActionResult
from server.flight.types import FlightError

router = APIRouter(
    prefix="/api/flight", tags=["flight"], dependencies=[Authorized], responses=responses(401, 403)
)

Action = Literal["arm", "disarm", "takeoff", "land", "rtl", "hold", "engage", "disengage"]


@router.post("/{action}", responses=responses(409))
async def flight(action: Action, mission: MissionDep) -> ActionResult:
    """Send one flight action to the vehicle; 409 with the vehicle's reason when refused."""
    try:
        result = await mission.flight(action)
    except FlightError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    return ActionResult(action=action, detail=str(result.get("detail", "")))
