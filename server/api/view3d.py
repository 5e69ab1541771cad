"""The viser 3D view through the app, behind the operator token.

viser runs its own HTTP + WebSocket server with no authentication of its own, so it binds a loopback
address only (`server.viser_host`) and the page reaches it here, on the app's own origin:
- `POST /api/view3d/session` (operator token) sets an HttpOnly, SameSite=Strict cookie scoped to
  `/view3d` whose value is derived from the token (an HMAC: the token itself never goes in a cookie);
- `GET /view3d/...` relays viser's client page (one self-contained index.html) to a holder of the cookie;
- `WS /view3d` (the address viser's client derives from its page's URL) relays both directions of the
  scene's WebSocket, for a holder of the cookie from the page's own Origin.
So a GCS that binds beyond localhost serves the 3D view to its operator and to nobody else, and the page
can reach into the same-origin iframe (web/view3d.js hides viser's own software-WebGL notice, which
the page's 3D panel already states).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
from typing import Any

import httpx
from fastapi import APIRouter, HTTPException, Request, Response, WebSocket, status
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.typing import Subprotocol

from server.api.deps import Authorized, MissionControl, MissionDep, same_origin
from server.api.errors import responses

router = APIRouter(tags=["view3d"])

COOKIE = "tar_view3d"
PATH = "/view3d"
# viser's client offers one subprotocol naming its version ("viser-v1.1.1"): relayed as offered.
VISER_PROTOCOL_PREFIX = "viser-v"


def cookie_value(token: str) -> str:
    """The 3D view's cookie for this operator token (hex HMAC-SHA256; changes with the token)."""
    return hmac.new(token.encode(), b"tar-gcs view3d", hashlib.sha256).hexdigest()


def _cookie_ok(given: str | None, token: str) -> bool:
    return given is not None and hmac.compare_digest(given.encode(), cookie_value(token).encode())


def _upstream(mission: MissionControl) -> str:
    url = mission.view3d_upstream
    if not url:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "this GCS runs no 3D view")
    return str(url)


@router.post(
    "/api/view3d/session",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=[Authorized],
    responses=responses(401, 403, 404),
)
async def open_view3d(request: Request, mission: MissionDep) -> Response:
    """Let this browser load the 3D view: sets the `/view3d` cookie (404 when the GCS runs none)."""
    _upstream(mission)
    resp = Response(status_code=status.HTTP_204_NO_CONTENT)
    resp.set_cookie(
        COOKIE, cookie_value(request.app.state.token), path=PATH, httponly=True, samesite="strict"
    )
    return resp


@router.get(PATH + "/{path:path}", include_in_schema=False)
async def view3d_page(path: str, request: Request, mission: MissionDep) -> Response:
    """viser's client files (its page is one index.html), for a holder of the cookie."""
    if not _cookie_ok(request.cookies.get(COOKIE), request.app.state.token):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "open the 3D view from the operator page")
    upstream = _upstream(mission)
    try:
        async with httpx.AsyncClient(timeout=10.0) as client:
            got = await client.get(f"{upstream}/{path}")
    except httpx.HTTPError as exc:
        raise HTTPException(status.HTTP_502_BAD_GATEWAY, f"3D view server not answering: {exc}") from exc
    kind = got.headers.get("content-type", "application/octet-stream")
    return Response(got.content, status_code=got.status_code, media_type=kind,
                    headers={"Cache-Control": "no-store"})  # fmt: skip


async def _pump(source: Any, sink: Any) -> None:
    """Copy messages one way until `source` closes; text stays text, bytes stay bytes."""
    async for message in source:
        await sink(message)


@router.websocket(PATH)
async def view3d_ws(websocket: WebSocket) -> None:
    """Relay viser's scene WebSocket for a holder of the cookie from the page's own Origin (else 1008)."""
    mission = websocket.app.state.mission
    upstream = mission.view3d_upstream
    offered = [p for p in websocket.scope.get("subprotocols") or () if p.startswith(VISER_PROTOCOL_PREFIX)]
    if not same_origin(websocket) or not _cookie_ok(websocket.cookies.get(COOKIE), websocket.app.state.token):
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="open the 3D view from the page")
        return
    if not upstream or not offered:
        await websocket.close(code=status.WS_1008_POLICY_VIOLATION, reason="no 3D view here")
        return
    ws_url = "ws" + str(upstream).removeprefix("http")
    try:
        remote = await connect(
            ws_url, subprotocols=[Subprotocol(offered[0])], max_size=None, compression=None, open_timeout=10.0
        )
    except (OSError, InvalidHandshake, InvalidURI, TimeoutError):
        await websocket.close(code=status.WS_1011_INTERNAL_ERROR, reason="3D view server not answering")
        return
    await websocket.accept(subprotocol=remote.subprotocol)

    async def to_browser(message: str | bytes) -> None:
        if isinstance(message, bytes):
            await websocket.send_bytes(message)
        else:
            await websocket.send_text(message)

    async def from_browser() -> None:
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                return
            data = msg.get("bytes")
            await remote.send(data if data is not None else msg.get("text") or "")

    tasks = [asyncio.create_task(_pump(remote, to_browser)), asyncio.create_task(from_browser())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await remote.close()
        with contextlib.suppress(RuntimeError, ConnectionClosed):
            await websocket.close()
