"""Run-time settings: gains, filter, limits, geofence, tau, thresholds, re-detection level."""

from __future__ import annotations

import copy
import typing
from enum import Enum
from typing import Annotated, Any

from fastapi import APIRouter
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Strict, ValidationError, create_model

from server.api.deps import Authorized, MissionDep
from server.api.errors import clean_errors, invalid, responses
from server.settings import FlightSettings, Settings, VisionSettings

router = APIRouter(
    prefix="/api/settings", tags=["settings"], dependencies=[Authorized], responses=responses(401, 403)
)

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


def _patch_of(section: type[BaseModel]) -> type[BaseModel]:
    """A model of `section` with every field optional (same types and bounds): a partial change of it."""
    fields: dict[str, Any] = {}
    for name, field in section.model_fields.items():
        info = copy.copy(field)
        info.default = None
        kind: Any = field.annotation  # a type expression, made stricter and optional below
        if kind in (bool, int, float):  # JSON's own type only: no `false` taken for 0.0, no "2" for 2
            kind = Annotated[kind, Strict()]
        fields[name] = (kind | None, info)
    return create_model(f"{section.__name__}Patch", __config__=ConfigDict(extra="forbid"), **fields)


class SettingsPatch(BaseModel):
    """A partial change of the run-time editable sections; any other section or field is refused (422).

    The bounds of each field are in the OpenAPI document; rules across fields (min_alt_m < max_alt_m ...)
    are checked on the merged settings and refused with 422 as well.
    """

    model_config = ConfigDict(extra="forbid")
    vision: _patch_of(VisionSettings) | None = None  # type: ignore[valid-type]
    flight: _patch_of(FlightSettings) | None = None  # type: ignore[valid-type]


@router.put("", responses=responses(400))
async def put_settings(mission: MissionDep, patch: SettingsPatch) -> dict[str, Any]:
    """Change some editable settings: {"flight": {"max_horizontal_m_s": 1.5}}. Unsafe values -> 422."""
    changes = {k: v for k, v in patch.model_dump(exclude_unset=True, exclude_none=True).items() if v}
    try:
        updated = await mission.update_settings(changes)
    except ValidationError as exc:
        raise RequestValidationError(clean_errors(exc.errors(), prefix=("body",))) from exc
    except ValueError as exc:  # a refusal of the mission's own (its message names fields, not values)
        raise invalid(str(exc).splitlines()[0]) from exc
    return _view(updated)
