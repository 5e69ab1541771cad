"""Dependencies shared by the routers: the mission engine, settings, and the operator token check."""

from __future__ import annotations

import secrets
from collections.abc import AsyncIterator
from typing import Annotated, Any, Protocol
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.pipeline.types import Query as TargetQuery
from server.settings import Settings


class MissionControl(Protocol):
    """What the API needs from the mission engine (server.mission.Mission implements it)."""

    settings: Settings

    @property
    def view3d_upstream(self) -> str | None: ...  # viser's loopback address, None without a 3D view

    def snapshot(self) -> dict[str, Any]: ...
    async def set_target(self, query: TargetQuery, frame: int | None = None) -> None: ...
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


bearer = HTTPBearer(auto_error=False, description="the operator token printed by `tar-gcs serve`")


def require_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> None:
    """Refuse control requests without the operator token: 401 when absent, 403 when wrong.

    Only the `Authorization: Bearer TOKEN` header counts: a token in the URL would land in access logs,
    browser history and Referer headers.
    """
    if credentials is None or not credentials.credentials:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "operator token required (Authorization: Bearer)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not _token_ok(credentials.credentials, request.app.state.token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "wrong operator token")


# WebSockets (browsers cannot set their headers): the client offers two subprotocols, PROTOCOL and
# TOKEN_PREFIX + the token's UTF-8 bytes in hex (any token fits a subprotocol's allowed characters so);
# the server accepts with PROTOCOL, so the token never travels back.
PROTOCOL = "tar-gcs"
TOKEN_PREFIX = "tar-token."


def ws_offered_token(websocket: WebSocket) -> str | None:
    """The token a WebSocket's client offered as a subprotocol, None when none (or not hex UTF-8)."""
    for proto in websocket.scope.get("subprotocols") or ():
        if proto.startswith(TOKEN_PREFIX):
            try:
                return bytes.fromhex(proto[len(TOKEN_PREFIX) :]).decode()
            except ValueError:
                return None
    return None


def same_origin(websocket: WebSocket) -> bool:
    """True when the handshake carries no Origin (not a browser) or one naming this server's Host."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    host = websocket.headers.get("host", "")
    return urlsplit(origin).netloc.lower() == host.lower() and bool(host)


async def ws_accept(websocket: WebSocket, *, full: bool = False) -> bool:
    """Accept a WebSocket with the token offered and the page's own Origin; else close it with 1008
    (policy violation), or with 1013 (try again later) when `full` and it is otherwise acceptable.

    Returns:
        True when accepted (with subprotocol PROTOCOL), False when refused (already closed).
    """
    code = status.WS_1008_POLICY_VIOLATION
    if not same_origin(websocket):
        reason = "foreign Origin"
    elif not _token_ok(ws_offered_token(websocket), websocket.app.state.token):
        reason = f"operator token required (subprotocols {PROTOCOL!r} and {TOKEN_PREFIX!r} + hex token)"
    else:
        await websocket.accept(subprotocol=PROTOCOL)
        if not full:
            return True
        # accepted first: a close before the handshake is an HTTP 403 to the client, whatever its code
        code, reason = status.WS_1013_TRY_AGAIN_LATER, "too many clients (server.max_video_clients)"
    await websocket.close(code=code, reason=reason)
    return False


MissionDep = Annotated[MissionControl, Depends(get_mission)]
WsMissionDep = Annotated[MissionControl, Depends(get_ws_mission)]
Authorized = Depends(require_token)
