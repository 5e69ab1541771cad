"""Request and response bodies of the API (pixels: x right, y down; boxes XYXY)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

# strict: a JSON number only (no true/false or "1" coerced to a coordinate)
FiniteFloat = Annotated[float, Field(allow_inf_nan=False, strict=True)]


class ClickBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: FiniteFloat = Field(description="pixel column in the camera frame")
    y: FiniteFloat = Field(description="pixel row in the camera frame")


class BoxBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    box: Annotated[
        list[FiniteFloat], Field(min_length=4, max_length=4, description="[x0, y0, x1, y1] pixels")
    ]


class ActionResult(BaseModel):
    ok: bool = True
    action: str
    detail: str = ""
