"""Target selection: click, box, template upload, clear."""

from __future__ import annotations

import cv2
import numpy as np
from fastapi import APIRouter, HTTPException, UploadFile, status

from server.api.deps import Authorized, MissionDep
from server.api.schemas import ActionResult, BoxBody, ClickBody
from server.pipeline.errors import PipelineError, QueryError
from server.pipeline.types import Box, Click, Template

router = APIRouter(prefix="/api/target", tags=["target"], dependencies=[Authorized])

MAX_UPLOAD_BYTES = 10 * 1024 * 1024


async def _apply(mission: MissionDep, query: Click | Box | Template, what: str) -> ActionResult:
    try:
        await mission.set_target(query)
    except QueryError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    except PipelineError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    return ActionResult(action=what, detail="query queued; watch track.state")


@router.post("/click")
async def click(body: ClickBody, mission: MissionDep) -> ActionResult:
    """Select the object under a pixel of the current frame."""
    return await _apply(mission, Click(body.x, body.y), "click")


@router.post("/box")
async def box(body: BoxBody, mission: MissionDep) -> ActionResult:
    """Select the object inside a box [x0, y0, x1, y1] of the current frame."""
    return await _apply(mission, Box(*body.box), "box")


async def read_image_upload(image: UploadFile) -> np.ndarray:
    """Read an uploaded picture (<= 10 MB) and decode it to HxWx3 uint8 RGB, or raise 413/415."""
    data = await image.read(MAX_UPLOAD_BYTES + 1)
    if len(data) > MAX_UPLOAD_BYTES:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, "template larger than 10 MB")
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if decoded is None:
        raise HTTPException(
            status.HTTP_415_UNSUPPORTED_MEDIA_TYPE, "template is not a decodable image (PNG, JPEG, ...)"
        )
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


@router.post("/template")
async def template(image: UploadFile, mission: MissionDep) -> ActionResult:
    """Select the object shown in an uploaded picture (multipart field `image`)."""
    rgb = await read_image_upload(image)
    return await _apply(mission, Template(rgb), "template")


@router.delete("")
async def clear(mission: MissionDep) -> ActionResult:
    """Forget the target (tracking goes idle; an engaged follow stops commanding motion)."""
    await mission.clear_target()
    return ActionResult(action="clear")
