"""Target selection: click, box, template upload, text, clear.

A new query replaces the current one and `DELETE /api/target` forgets it; either way an acquisition still
running on the session's worker is dropped when it finishes (its generation is stale), and it is short: a
template is shrunk to the models' input size before it reaches the session (server/pictures.py).
"""

from __future__ import annotations

import asyncio
import functools

import numpy as np
from fastapi import APIRouter, HTTPException, Request, UploadFile, status

from server.api.deps import Authorized, MissionDep
from server.api.errors import invalid, responses
from server.api.schemas import ActionResult, BoxBody, ClickBody, TextBody
from server.pictures import NotAPictureError, PictureTooLargeError, read_picture
from server.pipeline.errors import PipelineError, QueryError, UnsupportedQueryError, one_line
from server.pipeline.types import Box, Click, Query, Template, Text

router = APIRouter(
    prefix="/api/target", tags=["target"], dependencies=[Authorized], responses=responses(401, 403)
)

MAX_UPLOAD_BYTES = 10 * 1024 * 1024


def _query_problem(query: Query, frame: tuple[object, object]) -> str:
    """Why a query was refused, without its values (the pipeline's message repeats the coordinates)."""
    size = f"the {frame[0]}x{frame[1]} frame" if all(frame) else "the frame"
    if isinstance(query, Click):
        return f"the click lies outside {size}"
    if isinstance(query, Box):
        return f"the box is empty (needs x1 > x0 and y1 > y0, at least 2 px) or lies outside {size}"
    if isinstance(query, Text):
        return "the text cannot be used as a query: describe the target in a few plain words"
    return "the template must be an RGB picture of at least 8x8 px"


async def _apply(mission: MissionDep, query: Query, what: str, frame: int | None = None) -> ActionResult:
    try:
        await mission.set_target(query, frame)
    except UnsupportedQueryError as exc:
        # the pipeline's message names the setting to configure and never the query itself
        raise HTTPException(status.HTTP_501_NOT_IMPLEMENTED, one_line(exc)) from exc
    except QueryError as exc:
        stream = mission.snapshot().get("stream") or {}
        size = (stream.get("width"), stream.get("height"))
        raise invalid(_query_problem(query, size)) from exc
    except PipelineError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from exc
    return ActionResult(action=what, detail="query queued; watch track.state")


@router.post("/click", responses=responses(400, 409))
async def click(body: ClickBody, mission: MissionDep) -> ActionResult:
    """Select the object under a pixel of the frame `frame` (default: the current one); 409 before the first
    frame or the models."""
    return await _apply(mission, Click(body.x, body.y), "click", body.frame)


@router.post("/box", responses=responses(400, 409))
async def box(body: BoxBody, mission: MissionDep) -> ActionResult:
    """Select the object inside a box [x0, y0, x1, y1] of the frame `frame` (default: the current one);
    409 as for a click."""
    return await _apply(mission, Box(*body.box), "box", body.frame)


async def read_image_upload(request: Request, image: UploadFile, max_pixels: int) -> np.ndarray:
    """Read an uploaded picture (<= 10 MB, <= max_pixels) as HxWx3 uint8 RGB, long side <= 1024 px.

    The header is checked before anything is decoded; the decoding runs on the app's picture pool (one
    thread: uploads decode one at a time, never on the event loop).

    Raises:
        HTTPException: 413 (file or pixel count over the limit), 415 (not PNG, JPEG, WebP or BMP).
    """
    data = await image.read(MAX_UPLOAD_BYTES + 1)
    if len(data) > MAX_UPLOAD_BYTES:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, "template larger than 10 MB")
    pool = getattr(request.app.state, "picture_pool", None)
    decode = functools.partial(read_picture, data, max_pixels=max_pixels)
    try:
        return await asyncio.get_running_loop().run_in_executor(pool, decode)
    except PictureTooLargeError as exc:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"template {exc}") from exc
    except NotAPictureError as exc:
        raise HTTPException(status.HTTP_415_UNSUPPORTED_MEDIA_TYPE, f"template is {exc}") from exc


@router.post("/template", responses=responses(400, 409, 415))
async def template(request: Request, image: UploadFile, mission: MissionDep) -> ActionResult:
    """Select the object shown in an uploaded picture (multipart field `image`: PNG, JPEG, WebP or BMP,
    <= 10 MB, <= `server.template_max_mpx` megapixels; GIF and TIFF are refused with 415)."""
    max_pixels = int(mission.settings.server.template_max_mpx * 1e6)
    rgb = await read_image_upload(request, image, max_pixels)
    return await _apply(mission, Template(rgb), "template")


@router.post("/text", responses=responses(400, 409, 501))
async def text(body: TextBody, mission: MissionDep) -> ActionResult:
    """Select the object that a description in words fits (`{"text": "the red car"}`, 1..200 characters
    once stripped); 501 with what to configure when no text-image model is (`models.clip_dir`), 409 as for
    a click."""
    return await _apply(mission, Text(body.text), "text")


@router.delete("")
async def clear(mission: MissionDep) -> ActionResult:
    """Forget the target (tracking goes idle; an engaged follow stops commanding motion)."""
    await mission.clear_target()
    return ActionResult(action="clear")
