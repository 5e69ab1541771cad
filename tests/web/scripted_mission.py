"""A scripted mission engine for the browser tests: real JPEG video at 30 fps, live state, recorded inputs.

It implements `server.api.deps.MissionControl` like `tests/api/fake_mission.py`, but streams real frames
(640x480 real-photo scenes from `tests.pipeline.scenes`, a cat going round an ellipse among distractors)
with `capture_wall_ms` in each header, and publishes state at `state_hz`. A test can read what the page
sent (`queries`, `actions`, `settings_puts`), flip the vehicle link and the video stream down and up
(`set_link`, `set_stream`) from another thread, and refuse text queries as a station without a text model
does (`text_unsupported`).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from typing import Any

import cv2
import numpy as np

from server.flight.types import FlightError
from server.pipeline.errors import UnsupportedQueryError
from server.pipeline.types import Box, Click, Query, Template, Text
from server.settings import Settings
from tests.pipeline import scenes

WIDTH, HEIGHT = scenes.WIDTH, scenes.HEIGHT

# flight action -> (armed, in_air, flight mode, offboard engaged); None = unchanged.
_ACTIONS: dict[str, tuple[bool | None, bool | None, str, bool]] = {
    "arm": (True, None, "HOLD", False),
    "disarm": (False, False, "HOLD", False),
    "takeoff": (True, True, "TAKEOFF", False),
    "land": (None, False, "LAND", False),
    "rtl": (None, None, "RTL", False),
    "hold": (None, None, "HOLD", False),
    "engage": (None, None, "OFFBOARD", True),
    "disengage": (None, None, "HOLD", False),
}


def encode_frames(n: int, quality: int = 85) -> tuple[list[bytes], list[Box | None], np.ndarray]:
    """Render and JPEG-encode one loop of the scene.

    Args:
        n: frames in the loop (the target goes once round its ellipse).
        quality: JPEG quality 0..100.

    Returns:
        (JPEG bytes per frame, the target's box per frame in XYXY frame pixels, the first frame as
        HxWx3 uint8 RGB).
    """
    jpegs: list[bytes] = []
    boxes: list[Box | None] = []
    first: np.ndarray | None = None
    for image, box in scenes.sequence(n, target="cat", distractors=("cup", "rocket")):
        first = image if first is None else first
        ok, buf = cv2.imencode(
            ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        jpegs.append(buf.tobytes())
        boxes.append(box)
    assert first is not None
    return jpegs, boxes, first


def _outline(box: Box, n: int = 24) -> list[list[float]]:
    """An ellipse inscribed in the box: a stand-in mask outline, [[x, y], ...] frame pixels."""
    cx, cy = box.center
    rx, ry = (box.x1 - box.x0) / 2.0, (box.y1 - box.y0) / 2.0
    return [
        [round(cx + rx * math.cos(2 * math.pi * k / n), 1), round(cy + ry * math.sin(2 * math.pi * k / n), 1)]
        for k in range(n)
    ]


class ScriptedMission:
    """A mission double with real video and live state (see the module docstring).

    Args:
        settings: the GCS settings (editable sections change through `update_settings`).
        fps: video frame rate, frames/s.
        state_hz: state publish rate, Hz.
        loop_frames: frames in one loop of the scene.
        acquire_s: time from a target query to `tracking`, s.
        view3d_upstream: a real viser server's address, relayed at /view3d (None: no 3D view).
    """

    def __init__(
        self,
        settings: Settings,
        *,
        fps: float = 30.0,
        state_hz: float = 15.0,
        loop_frames: int = 90,
        acquire_s: float = 0.3,
        view3d_upstream: str | None = None,
    ) -> None:
        self.settings = settings
        self.fps = fps
        self.state_hz = state_hz
        self.loop_frames = loop_frames
        self.acquire_s = acquire_s
        self.view3d_upstream = view3d_upstream
        self.queries: list[Query] = []
        self.actions: list[str] = []
        self.settings_puts: list[dict[str, Any]] = []
        self.refuse: set[str] = set()
        # set: a Text query raises UnsupportedQueryError with this message (no text model configured)
        self.text_unsupported: str | None = None
        self.events: list[dict[str, Any]] = []  # what snapshot()["events"] reports (the real engine's log)
        self.runs: list[dict[str, Any]] | None = None  # what list_runs() reports (None: its two defaults)
        self.link_up = True
        self.stream_up = True
        self.first_frame: np.ndarray | None = None
        self.jpegs: list[bytes] = []
        self.boxes: list[Box | None] = []
        self._vehicle: dict[str, Any] = {"armed": False, "in_air": False, "flight_mode": "HOLD"}
        self.offboard_reason = ""
        self.offboard_data_age_s: float | None = None  # while engaged: the target data's age (None: fresh)
        self._engaged = False
        self._target_since: float | None = None
        self._index = 0
        self._latest: tuple[dict[str, Any], bytes] | None = None
        self._new_frame: asyncio.Condition | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._t0 = time.monotonic()
        self._sent_fps = 0.0
        self._running = False

    # ----- lifecycle -----
    async def start(self) -> None:
        """Render the scene and start the 30 fps frame pump."""
        self.jpegs, self.boxes, self.first_frame = await asyncio.to_thread(encode_frames, self.loop_frames)
        self._new_frame = asyncio.Condition()
        self._t0 = time.monotonic()
        self._running = True
        self._tasks.append(asyncio.create_task(self._pump()))

    async def stop(self) -> None:
        self._running = False
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    # ----- test controls (safe to call from another thread: plain attribute writes) -----
    def set_link(self, up: bool) -> None:
        """Flip the vehicle link: `vehicle.connected` follows."""
        self.link_up = up

    def reset(self) -> None:
        """Back to the start: default settings, no target, nothing recorded, link and stream up, disarmed."""
        self.settings = Settings()
        self.queries.clear()
        self.actions.clear()
        self.settings_puts.clear()
        self.refuse.clear()
        self.text_unsupported = None
        self.events.clear()
        self.runs = None
        self.link_up = self.stream_up = True
        self._vehicle = {"armed": False, "in_air": False, "flight_mode": "HOLD"}
        self._engaged = False
        self.offboard_reason = ""
        self.offboard_data_age_s = None
        self._target_since = None

    def set_stream(self, up: bool) -> None:
        """Flip the video stream: no frames while down, `stream.connected` false."""
        self.stream_up = up

    # ----- video -----
    async def _pump(self) -> None:
        assert self._new_frame is not None
        period = 1.0 / self.fps
        next_t = time.monotonic()
        window: list[float] = []
        while self._running:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self.stream_up:
                window.clear()
                self._sent_fps = 0.0
                continue
            i = self._index % self.loop_frames
            header = {
                "frame": self._index,
                "capture_wall_ms": time.time() * 1000.0,
                "width": WIDTH,
                "height": HEIGHT,
                "track": self._track(i),
            }
            self._index += 1
            now = time.monotonic()
            window = [t for t in window if now - t < 1.0] + [now]
            self._sent_fps = float(len(window))
            async with self._new_frame:
                self._latest = (header, self.jpegs[i])
                self._new_frame.notify_all()

    async def frames(self) -> AsyncIterator[tuple[dict[str, Any], bytes]]:
        """Each new frame once (a slow consumer skips to the latest): (header, JPEG bytes)."""
        assert self._new_frame is not None
        seen = [-1]
        while self._running:
            async with self._new_frame:
                await self._new_frame.wait_for(
                    lambda: self._latest is not None and self._latest[0]["frame"] != seen[0]
                )
                assert self._latest is not None
                header, jpeg = self._latest
            seen[0] = header["frame"]
            yield header, jpeg

    # ----- state -----
    def _track(self, i: int | None = None) -> dict[str, Any]:
        idle = {"frame": None, "settings": None, "redetections": 0, "outline": None, "latency_ms": {},
                "error": None, "models_ready": True}  # fmt: skip
        if self._target_since is None:
            return {**idle, "state": "idle", "box": None, "score": None, "phase": "idle", "phase_s": None}
        since = time.monotonic() - self._target_since
        if since < self.acquire_s:
            return {
                **idle,
                "state": "acquiring",
                "box": None,
                "score": None,
                "phase": "acquiring",
                "phase_s": since,
            }
        i = self._index % self.loop_frames if i is None else i
        box = self.boxes[i] if self.boxes else None
        if box is None or not self.stream_up:
            return {**idle, "state": "lost", "box": None, "score": None, "phase": "lost", "phase_s": None}
        return {
            **idle, "state": "tracking", "box": box.as_list(), "score": 0.82, "outline": _outline(box),
            "phase": "tracking", "phase_s": since - self.acquire_s,
        }  # fmt: skip

    def _truth(self) -> dict[str, list[float]]:
        t = time.monotonic() - self._t0
        target = [8.0 * math.cos(0.2 * t), 8.0 * math.sin(0.2 * t), 0.0]
        drone = [target[0] - 2.0 * math.cos(0.2 * t - 0.3), target[1] - 2.0 * math.sin(0.2 * t - 0.3), -5.0]
        return {"drone": [round(v, 3) for v in drone], "target": [round(v, 3) for v in target]}

    def snapshot(self) -> dict[str, Any]:
        """The state the API and /ws/state report, in the real engine's shape (server.api.status_model)."""
        truth = self._truth()
        v = self._vehicle
        return {
            "t": time.time(),  # the GCS's clock, as the real engine's (the page estimates its offset)
            "vehicle": {
                "connected": self.link_up, "armed": v["armed"],
                "flight_mode": v["flight_mode"] if self.link_up else "UNKNOWN", "in_air": v["in_air"],
                "position_ned": truth["drone"], "velocity_ned_m_s": [0.0, 0.0, 0.0], "yaw_deg": 0.0,
                "relative_alt_m": -truth["drone"][2] if v["in_air"] else 0.0, "battery": 87.0,
                "gps_fix": "3D", "gps_satellites": 10, "health_ok": self.link_up,
                "local_position_ok": self.link_up,
                "error": None if self.link_up else "no heartbeat from the scripted vehicle",
            },
            "track": self._track(),
            "stream": {
                "connected": self.stream_up, "stale": not self.stream_up, "fps": self._sent_fps,
                "latency_ms": 35.0 if self.stream_up else 0.0, "dropped": 0, "reconnects": 0,
                "age_s": 0.03 if self.stream_up else None, "width": WIDTH, "height": HEIGHT,
                "error": None if self.stream_up else "no frames from the scripted stream",
            },
            "offboard": {
                "engaged": self._engaged, "state": "engaged" if self._engaged else "idle",
                "reason": self.offboard_reason, "perception": "pipeline",
                "stale": self._engaged and (self.offboard_data_age_s or 0.0) > 0.3,
                "data_age_s": (self.offboard_data_age_s or 0.03) if self._engaged else None,
                "command": {"forward_m_s": 0.0, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 0.0},
            },
            "truth": {**truth, "visible": True, "target_box": None},
            "target_ground": None,
            "dtw": {"mean_m": round(1.0 + 0.2 * math.sin(time.monotonic() - self._t0), 3)},
            "run": {"id": None, "recording": self._engaged},
            "viser_url": "/view3d" if self.view3d_upstream else None,
            "events": self.events[-15:],
        }  # fmt: skip

    async def states(self) -> AsyncIterator[dict[str, Any]]:
        while self._running:
            yield self.snapshot()
            await asyncio.sleep(1.0 / self.state_hz)

    # ----- control -----
    async def set_target(self, query: Query, frame: int | None = None) -> None:
        if isinstance(query, Click | Box):
            query.validate(WIDTH, HEIGHT)
        if isinstance(query, Template):
            query.validate()
        if isinstance(query, Text) and self.text_unsupported is not None:
            raise UnsupportedQueryError(self.text_unsupported)
        self.queries.append(query)
        self._target_since = time.monotonic()

    async def clear_target(self) -> None:
        self._target_since = None

    async def flight(self, action: str) -> dict[str, Any]:
        if action in self.refuse:
            raise FlightError(f"{action} refused: vehicle not armed")
        self.actions.append(action)
        armed, in_air, mode, engaged = _ACTIONS[action]
        if armed is not None:
            self._vehicle["armed"] = armed
        if in_air is not None:
            self._vehicle["in_air"] = in_air
        self._vehicle["flight_mode"] = mode
        self._engaged = engaged
        return {"detail": f"{action} accepted"}

    async def update_settings(self, patch: dict[str, Any]) -> Settings:
        """Merge and re-validate (unsafe values raise pydantic's ValidationError, as the real engine)."""
        self.settings_puts.append(patch)
        merged = self.settings.model_dump()
        for section, values in patch.items():
            merged[section].update(values)
        self.settings = Settings(**merged)
        return self.settings

    def list_runs(self) -> list[dict[str, Any]]:
        """What GET /api/runs lists: `runs` when a test set it, else two short-id runs."""
        return self.runs if self.runs is not None else [
            {
                "id": "run-0002",
                "started": "2026-01-02T10:00:00",
                "duration_s": 61.0,
                "mean_dtw_m": 0.84,
                "redetections": 2,
            },
            {"id": "run-0001", "started": "2026-01-01T09:00:00", "duration_s": 30.0},
        ]  # fmt: skip

    def get_run(self, run_id: str) -> dict[str, Any]:
        for run in self.list_runs():
            if run["id"] == run_id:
                return run
        raise KeyError(run_id)

    def replay_run(self, run_id: str) -> dict[str, Any]:
        self.get_run(run_id)
        self.actions.append(f"replay {run_id}")
        return {"id": run_id, "replayed": True, "points": 10}
