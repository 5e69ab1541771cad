"""create_app(settings): the FastAPI app. The lifespan builds and owns the long-lived parts."""

from __future__ import annotations

import os
import secrets
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from server.api import flight, live, runs, status, target, view3d
from server.api import settings as settings_api
from server.api.errors import method_not_allowed_handler, responses, validation_error_handler
from server.api.limits import BodyLimitMiddleware
from server.settings import Settings

WEB_DIR = Path(__file__).resolve().parent.parent / "web"

MissionFactory = Callable[[Settings], Any]


def operator_token(settings: Settings) -> str:
    """The operator token: settings, else env TAR_GCS_TOKEN, else a fresh random one."""
    return settings.server.token or os.environ.get("TAR_GCS_TOKEN") or secrets.token_urlsafe(18)


def _default_mission(settings: Settings) -> Any:
    from server.mission import Mission

    return Mission(settings)


def create_app(
    settings: Settings, *, mission_factory: MissionFactory | None = None, token: str | None = None
) -> FastAPI:
    """Build the app. `mission_factory(settings)` makes the engine (tests pass a fake one)."""
    factory = mission_factory or _default_mission

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        mission = factory(settings)
        await mission.start()
        app.state.mission = mission
        # uploaded pictures decode here, one at a time, off the event loop (server/api/target.py)
        app.state.picture_pool = ThreadPoolExecutor(1, thread_name_prefix="pictures")
        try:
            yield
        finally:
            app.state.picture_pool.shutdown(wait=False, cancel_futures=True)
            await mission.stop()

    # every request body is capped (BodyLimitMiddleware): 413 is a possible answer of every route
    app = FastAPI(title="TAR GCS", version="0.1.0", lifespan=lifespan, responses=responses(413))
    app.state.token = token or operator_token(settings)
    app.state.settings = settings
    for module in (status, target, flight, settings_api, runs, live, view3d):
        app.include_router(module.router)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(405, method_not_allowed_handler)
    app.add_middleware(BodyLimitMiddleware)
    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")

    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(WEB_DIR / "index.html", headers={"Cache-Control": "no-store"})

    return app
