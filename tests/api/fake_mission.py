"""A fake mission engine for API unit tests (the real one is tested end to end elsewhere)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import numpy as np

from server.flight.types import FlightError
from server.pipeline.errors import UnsupportedQueryError
from server.pipeline.types import Box, Click, Query, Template, Text
from server.settings import Settings


class FakeMission:
    """Records what the API asked for; validates queries against a 640x480 frame like the real one."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.view3d_upstream: str | None = None  # no 3D view
        self.queries: list[Query] = []
        self.actions: list[str] = []
        self.started = False
        self.stopped = False
        self.refuse: set[str] = set()
        # set: a Text query raises UnsupportedQueryError with this message (no text model configured)
        self.text_unsupported: str | None = None

    async def start(self) -> None:
        self.started = True

    async def stop(self) -> None:
        self.stopped = True

    def snapshot(self) -> dict[str, Any]:
        """A whole snapshot as the real one has it (server.api.status_model.StatusResponse)."""
        return {
            "t": 0.0,
            "vehicle": {
                "connected": True, "armed": False, "flight_mode": "HOLD", "in_air": False,
                "position_ned": [0.0, 0.0, 0.0], "velocity_ned_m_s": [0.0, 0.0, 0.0], "yaw_deg": 0.0,
                "relative_alt_m": 0.0, "battery": 99.0, "gps_fix": "FIX_3D", "gps_satellites": 10,
                "health_ok": True, "local_position_ok": True, "error": None,
            },
            "track": {
                "state": "idle", "box": None, "score": None, "frame": None, "phase": "idle", "phase_s": None,
                "settings": None, "redetections": 0, "outline": None, "latency_ms": {}, "error": None,
                "models_ready": True,
            },
            "stream": {
                "connected": True, "stale": False, "fps": 30.0, "latency_ms": 40.0, "dropped": 0,
                "reconnects": 0, "age_s": 0.03, "error": None, "width": 640, "height": 480,
            },
            "offboard": {
                "engaged": False, "state": "idle", "reason": None, "perception": "pipeline",
                "stale": False, "data_age_s": None,
                "command": {"forward_m_s": 0.0, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 0.0},
            },
            "truth": None, "target_ground": None, "dtw": None, "run": {"id": None, "recording": False},
            "viser_url": None, "events": [],
        }  # fmt: skip

    async def set_target(self, query: Query, frame: int | None = None) -> None:
        if isinstance(query, Click | Box):
            query.validate(640, 480)
        if isinstance(query, Template):
            query.validate()
        if isinstance(query, Text) and self.text_unsupported is not None:
            raise UnsupportedQueryError(self.text_unsupported)
        self.queries.append(query)

    async def clear_target(self) -> None:
        self.queries.clear()

    async def flight(self, action: str) -> dict[str, Any]:
        if action in self.refuse:
            raise FlightError(f"{action} refused: vehicle not armed")
        self.actions.append(action)
        return {"detail": "ok"}

    async def update_settings(self, patch: dict[str, Any]) -> Settings:
        merged = self.settings.model_dump()
        for section, values in patch.items():
            merged[section].update(values)
        self.settings = Settings(**merged)
        return self.settings

    async def states(self) -> AsyncIterator[dict[str, Any]]:
        for _ in range(3):
            yield self.snapshot()
            await asyncio.sleep(0.01)

    async def frames(self) -> AsyncIterator[tuple[dict[str, Any], bytes]]:
        import cv2

        ok, jpeg = cv2.imencode(".jpg", np.zeros((480, 640, 3), np.uint8))
        assert ok
        for i in range(2):
            yield {"frame": i, "capture_wall_ms": 0}, jpeg.tobytes()
            await asyncio.sleep(0.01)

    def list_runs(self) -> list[dict[str, Any]]:
        return [{"id": "run-1", "started": "2026-01-01T00:00:00", "duration_s": 3.0}]

    def get_run(self, run_id: str) -> dict[str, Any]:
        if run_id != "run-1":
            raise KeyError(run_id)
        return {"id": run_id}

    def replay_run(self, run_id: str) -> dict[str, Any]:
        if run_id != "run-1":
            raise KeyError(run_id)
        self.actions.append(f"replay {run_id}")
        return {"id": run_id, "replayed": True}
