"""Run-time settings: gains, filter, limits, geofence, tau, thresholds, re-detection level."""

from __future__ import annotations

import typing
from enum import Enum
from typing import Any

from fastapi import APIRouter, Body, HTTPException, status
from pydantic import BaseModel, ValidationError

from server.api.deps import Authorized, MissionDep
from server.settings import Settings

router = APIRouter(prefix="/api/settings", tags=["settings"], dependencies=[Authorized])

EDITABLE = ("vision", "flight")


def _choices(settings: Settings) -> dict[str, list[str]]:
    """Enum-valued fields of the editable sections -> their allowed values (for the page's selects)."""
    out: dict[str, list[str]] = {}
    for section in EDITABLE:
        model: BaseModel = getattr(settings, section)
        for name, field in type(model).model_fields.items():
            ann = field.annotation
            if isinstance(ann, type) and issubclass(ann, Enum):
                out[f"{section}.{name}"] = [m.value for m in ann]
            elif typing.get_origin(ann) is typing.Literal:
                out[f"{section}.{name}"] = [str(a) for a in typing.get_args(ann)]
    return out


def _view(settings: Settings) -> dict[str, Any]:
    return {
        "values": {s: getattr(settings, s).model_dump(mode="json") for s in EDITABLE},
        "choices": _choices(settings),
    }


@router.get("")
async def get_settings(mission: MissionDep) -> dict[str, Any]:
    """Current editable settings (`values`) and the allowed values of enum fields (`choices`)."""
    return _view(mission.settings)


@router.put("")
async def put_settings(mission: MissionDep, patch: dict[str, Any] = Body(...)) -> dict[str, Any]:  # noqa: B008
    """Change some editable settings: {"flight": {"max_horizontal_m_s": 1.5}}. Unsafe values -> 422."""
    bad = [k for k in patch if k not in EDITABLE]
    if bad:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            f"sections {bad} cannot change at run time (only {list(EDITABLE)})",
        )
    if not all(isinstance(v, dict) for v in patch.values()):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "each section must be an object")
    try:
        updated = await mission.update_settings(patch)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, msgs) from exc
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    return _view(updated)
