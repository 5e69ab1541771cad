"""Error answers of the API and their OpenAPI declarations.

Two shapes, both in the OpenAPI document: every 422 is FastAPI's validation error
(`{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}`, our own 422s included), every other error is
`{"detail": "one line"}`. Neither ever holds the client's input: FastAPI's `input` and `ctx` are dropped,
and so is the key of an unknown field (`extra_forbidden`: the client's own key is the last `loc` item).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.routing import Match

MAX_ERRORS = 10  # a body with a thousand bad items gets the first ten


class ErrorBody(BaseModel):
    """Every non-422 error: one line saying what is wrong (never the input)."""

    detail: str


_WHY = {
    400: "the body is not valid JSON or multipart",
    401: "operator token missing (Authorization: Bearer TOKEN)",
    403: "wrong operator token",
    404: "no such resource",
    409: "refused in the current state (the reason in `detail`)",
    413: "request body or picture too large",
    415: "not a picture in an accepted format",
    501: "this kind of query has no model configured (what to configure in `detail`)",
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """`responses=` for a route that can answer these error codes (besides 200 and 422)."""
    return {code: {"model": ErrorBody, "description": _WHY[code]} for code in codes}


def clean_errors(
    errors: Iterable[Mapping[str, Any]], prefix: Sequence[str | int] = ()
) -> list[dict[str, Any]]:
    """FastAPI/pydantic error dicts -> [{loc, msg, type}] without the input, ctx or client-chosen keys."""
    out: list[dict[str, Any]] = []
    for e in errors:
        loc = [x if isinstance(x, int) else str(x) for x in (*prefix, *e.get("loc", ()))]
        kind = str(e.get("type", "value_error"))
        if kind == "extra_forbidden" and loc:
            loc = loc[:-1]  # the unknown key is the client's
        out.append({"loc": loc, "msg": str(e.get("msg", "")), "type": kind})
        if len(out) == MAX_ERRORS:
            break
    return out


def invalid(
    msg: str, loc: Sequence[str | int] = ("body",), kind: str = "value_error"
) -> RequestValidationError:
    """A 422 in the validation-error shape (raise it): `msg` must not hold the client's input."""
    return RequestValidationError([{"loc": tuple(loc), "msg": msg, "type": kind}])


async def method_not_allowed_handler(request: Request, exc: Exception) -> JSONResponse:
    """405 whose `Allow` lists the methods of every route on the path (Starlette names only the first)."""
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches(request.scope)
        if match is not Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    allow = ", ".join(sorted(methods))
    return JSONResponse({"detail": "Method Not Allowed"}, status_code=405, headers={"Allow": allow})


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    """422 with where (`loc`), what (`msg`) and the error's `type`; never the offending input."""
    errors = clean_errors(exc.errors()) if isinstance(exc, RequestValidationError) else []
    if not errors:
        errors = [{"loc": [], "msg": "invalid request", "type": "value_error"}]
    return JSONResponse(status_code=422, content={"detail": errors})
