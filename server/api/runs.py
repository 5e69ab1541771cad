"""Recorded runs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, HTTPException, status

from server.api.deps import Authorized, MissionDep
from server.api.errors import responses

router = APIRouter(
    prefix="/api/runs", tags=["runs"], dependencies=[Authorized], responses=responses(401, 403)
)


@router.get("")
async def list_runs(mission: MissionDep) -> dict[str, Any]:
    """All recorded runs, newest first: id, started, duration_s, mean_dtw_m (when scored), redetections."""
    return {"runs": mission.list_runs()}


@router.get("/{run_id}", responses=responses(404))
async def get_run(run_id: str, mission: MissionDep) -> dict[str, Any]:
    """One run's metadata, summary and trajectories; 404 when unknown."""
    return _known(mission.get_run, run_id)


@router.post("/{run_id}/replay", responses=responses(404))
async def replay_run(run_id: str, mission: MissionDep) -> dict[str, Any]:
    """Show a recorded run's drone and target trajectories in the 3D view; 404 when unknown."""
    return _known(mission.replay_run, run_id)


def _known(action: Callable[[str], dict[str, Any]], run_id: str) -> dict[str, Any]:
    """`action(run_id)`, with an unknown run (KeyError) answered 404."""
    try:
        return action(run_id)
    except KeyError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such run") from exc
