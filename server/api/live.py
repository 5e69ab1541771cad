"""Live WebSockets: state (JSON) and video (binary: u32 LE header length, JSON header, JPEG).

Both need the operator token as a subprotocol and the page's own Origin (server.api.deps.ws_accept).
"""

from __future__ import annotations

import json
import struct

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.deps import WsMissionDep, ws_accept

router = APIRouter(tags=["live"])


@router.websocket("/ws/state")
async def state_ws(websocket: WebSocket, mission: WsMissionDep) -> None:
    """Push the state snapshot at the engine's publish rate (>= 10 Hz)."""
    if not await ws_accept(websocket):
        return
    try:
        async for snap in mission.states():
            await websocket.send_text(json.dumps(snap))
    except (WebSocketDisconnect, RuntimeError):
        return


@router.websocket("/ws/video")
async def video_ws(websocket: WebSocket, mission: WsMissionDep) -> None:
    """Push each new camera frame as JPEG; a slow client gets the latest frame, never a backlog.

    At most `server.max_video_clients` at once (each costs the server ~1 MB/s of sends on the event loop
    that also answers the API); one more is refused with 1013 (try again later).
    """
    state = websocket.app.state
    clients = getattr(state, "video_clients", 0)
    if not await ws_accept(websocket, full=clients >= mission.settings.server.max_video_clients):
        return
    state.video_clients = getattr(state, "video_clients", 0) + 1
    try:
        async for header, jpeg in mission.frames():
            head = json.dumps(header).encode()
            await websocket.send_bytes(struct.pack("<I", len(head)) + head + jpeg)
    except (WebSocketDisconnect, RuntimeError):
        return
    finally:
        state.video_clients -= 1
