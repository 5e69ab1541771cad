"""Dependencies shared by the routers: the mission engine, settings, and the operator token check."""

from __future__ import annotations

import secrets
from collections.abc import AsyncIterator
from typing import Annotated, Any, Protocol

from fastapi import Depends, Header, HTTPException, Query, Request, WebSocket, status

from server.pipeline.types import Query as TargetQuery
from server.settings import Settings


class MissionControl(Protocol):
    """What the API needs from the mission engine (server.mission.Mission implements it)."""

    settings: Settings

    def snapshot(self) -> dict[str, Any]: ...
    async def set_target(self, query: TargetQuery) -> None: ...
    async def clear_target(self) -> None: ...
    async def flight(self, action: str) -> dict[str, Any]: ...
    async def update_settings(self, patch: dict[str, Any]) -> Settings: ...
    def states(self) -> AsyncIterator[dict[str, Any]]: ...
    def frames(self) -> AsyncIterator[tuple[dict[str, Any], bytes]]: ...
    def list_runs(self) -> list[dict[str, Any]]: ...
    def get_run(self, run_id: str) -> dict[str, Any]: ...
    def replay_run(self, run_id: str) -> dict[str, Any]: ...


def get_mission(request: Request) -> MissionControl:
    return request.app.state.mission


def get_ws_mission(websocket: WebSocket) -> MissionControl:
    return websocket.app.state.mission


def _token_ok(given: str | None, expected: str) -> bool:
    return given is not None and secrets.compare_digest(given.encode(), expected.encode())


def require_token(
    request: Request,
    authorization: Annotated[str | None, Header()] = None,
    x_tar_token: Annotated[str | None, Header()] = None,
    token: Annotated[str | None, Query()] = None,
) -> None:
    """Refuse control requests without the operator token: 401 when absent, 403 when wrong."""
    given = x_tar_token or token
    if authorization and authorization.lower().startswith("bearer "):
        given = authorization[7:].strip()
    if not given:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "operator token required (Authorization: Bearer)")
    if not _token_ok(given, request.app.state.token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong operator token")


async def ws_token_ok(websocket: WebSocket) -> bool:
    """Check a WebSocket's ?token=; closes it with 1008 (policy violation) when missing or wrong."""
    if _token_ok(websocket.query_params.get("token"), websocket.app.state.token):
        return True
    await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="operator token required")
    return False


MissionDep = Annotated[MissionControl, Depends(get_mission)]
WsMissionDep = Annotated[MissionControl, Depends(get_ws_mission)]
Authorized = Depends(require_token)
