"""Request and response bodies of the API (pixels: x right, y down; boxes XYXY)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from server.pipeline.types import TEXT_MAX_CHARS

# strict: a JSON number only (no true/false or "1" coerced to a coordinate)
FiniteFloat = Annotated[float, Field(allow_inf_nan=False, strict=True)]
FrameIndex = Annotated[int, Field(ge=0, strict=True)]
# stripped before its length is checked: "   " is refused as empty
QueryText = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=TEXT_MAX_CHARS, strict=True)
]


FRAME_DOC = (
    "index of the video frame the operator saw when giving the query (the `frame` of /ws/video's header): "
    "the query is applied on that frame and tracked forward to the present; omitted: the current frame"
)


class ClickBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: FiniteFloat = Field(description="pixel column in the camera frame")
    y: FiniteFloat = Field(description="pixel row in the camera frame")
    frame: FrameIndex | None = Field(default=None, description=FRAME_DOC)


class BoxBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    box: Annotated[
        list[FiniteFloat], Field(min_length=4, max_length=4, description="[x0, y0, x1, y1] pixels")
    ]
    frame: FrameIndex | None = Field(default=None, description=FRAME_DOC)


class TextBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: QueryText = Field(
        description="what the target looks like, in words (e.g. `the red car`): 1..200 characters once "
        "leading and trailing whitespace is stripped"
    )


class ActionResult(BaseModel):
    ok: bool = True
    action: str
    detail: str = ""
