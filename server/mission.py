"""The mission engine: frame source -> TrackSession -> Servo -> OffboardSession -> Vehicle.

Owns the parts' lifetimes, publishes one state snapshot at `publish_hz` (>= 10 Hz), streams video frames to
subscribers, records runs (engage -> disengage) and keeps running when the stream or the vehicle link drops.
Threads: the vision loop (server.vision_loop) on its own thread; the flight side (vehicle, offboard stream,
truth, publishing) on its own event loop thread (server.loop_thread); the web server keeps its own loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from server.factory import build_geofence, build_offboard, build_source, build_track_session
from server.flight.offboard import FlightEvent, Limits, SessionState
from server.flight.types import FlightError, VelocityCommand
from server.flight.vehicle import MavsdkVehicle, Vehicle
from server.flight.view_keeping import ViewBounds
from server.follow import FollowController
from server.hub import LatestHub
from server.loop_thread import LoopThread
from server.mission_state import snapshot
from server.pipeline.errors import PipelineError
from server.pipeline.types import Box, Click, Query, Template, Text, TrackStatus
from server.runs import Runs, live_dtw
from server.settings import Settings
from server.target_ground import TargetGround
from server.truth import TruthReceiver
from server.vision_loop import VisionLoop, VisionOutput, video_message

log = logging.getLogger(__name__)

ACTIONS = ("arm", "disarm", "takeoff", "land", "rtl", "hold", "engage", "disengage")


class Mission:
    """The GCS's engine (implements server.api.deps.MissionControl).

    Args:
        settings: validated settings.
        vehicle: a Vehicle (default: MavsdkVehicle on settings.connection.mavlink_url).
        perception: "pipeline" (track with the models) or "oracle" (servo on the truth stream's target box).
        viz: start the viser 3D view.
        runs_dir: where run folders go (default settings.server.runs_dir).
    """

    def __init__(
        self,
        settings: Settings,
        *,
        vehicle: Vehicle | None = None,
        perception: str = "pipeline",
        viz: bool = True,
        runs_dir: Path | None = None,
        publish_hz: float = 15.0,
    ) -> None:
        if perception not in ("pipeline", "oracle"):
            raise ValueError(f"perception must be pipeline or oracle, not {perception!r}")
        self.settings = settings
        self.perception = perception
        self.publish_hz = publish_hz
        self.runs_dir = Path(runs_dir or settings.server.runs_dir)
        c = settings.connection
        self.vehicle: Vehicle = vehicle or MavsdkVehicle(
            c.mavlink_url,
            c.connect_timeout_s,
            link_timeout_s=settings.flight.link_timeout_s,
            on_reboot=self._on_vehicle_reboot,
        )
        self.offboard = build_offboard(self.vehicle, settings, on_event=self._on_flight_event)
        self.truth = TruthReceiver(on_record=self._on_truth)
        # the servo's one owner: the vision thread (commands go to the flight loop)
        self.follow = FollowController(
            settings, perception, self.truth, lambda *a: self._flight.call_soon(self._submit, *a)
        )
        self.vision = VisionLoop(
            lambda: build_source(settings),
            lambda: build_track_session(settings),
            self._on_vision,
            priority=settings.server.fast_path_priority,
            realtime=settings.server.fast_path_realtime,
        )
        self.state_hub: LatestHub[dict[str, Any]] = LatestHub()
        self.video_hub: LatestHub[tuple[dict[str, Any], bytes]] = LatestHub()
        self.events: deque[dict[str, Any]] = deque(maxlen=30)
        self.runs = Runs(self.runs_dir, self._event)
        self.run = self.runs.tracker  # the open run's recorder and live scores (the snapshot shows them)
        self.latest: VisionOutput | None = None
        self.command = VelocityCommand()
        self.vehicle_error: str | None = None
        self.truth_error: str | None = None
        self._want_viz = viz
        self.viz: Any = None
        self.camera: Any = None  # server.mavcam's MAVLink camera (settings.qgc.enabled)
        self.ground = TargetGround(settings.flight)  # the target's position on the ground
        self._tasks: list[asyncio.Task[None]] = []
        s = settings.server
        self._flight = LoopThread("flight", priority=s.fast_path_priority, realtime=s.fast_path_realtime)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_state: TrackStatus | None = None
        self._latency_ms = 0.0

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Start every part; none of them blocks start-up (connections retry in the background).

        The flight side (vehicle, offboard stream, truth, publishing) runs on its own event loop thread.
        """
        api_loop = asyncio.get_running_loop()
        self.state_hub.bind(api_loop)
        self.video_hub.bind(api_loop)
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        if self._want_viz:
            self._start_viz()
        self._flight.start()
        self._loop = self._flight.loop
        await self._flight.run(self._start_flight())
        self.vision.start()
        if self.settings.qgc.enabled:
            self._start_camera(api_loop)

    async def _start_flight(self) -> None:
        if self.settings.connection.truth_url:
            try:
                await self.truth.start(self.settings.connection.truth_url)
            except (OSError, ValueError) as exc:
                self.truth_error = f"truth stream: {exc}"
                log.error("%s", self.truth_error)
        self._tasks = [
            asyncio.create_task(self._connect_vehicle(), name="vehicle-connect"),
            asyncio.create_task(self._publish_loop(), name="publish"),
        ]

    def _start_viz(self) -> None:
        try:
            from server.viz import Scene3D

            s = self.settings.server
            self.viz = Scene3D(host=s.viser_host, port=s.viser_port)  # loopback: the app relays it
        except Exception as exc:  # the 3D view is optional: a busy port must not stop the GCS
            self._event("error", f"3D view unavailable: {exc}")

    def _start_camera(self, api_loop: asyncio.AbstractEventLoop) -> None:
        from mavudp.link import LinkError
        from server.mission_camera import start_camera

        try:
            self.camera = start_camera(self, api_loop)
        except LinkError as exc:  # a port in use must not stop the GCS (the message names the setting)
            self._event("error", f"MAVLink camera unavailable: {exc}")

    async def stop(self) -> None:
        """Stop everything; an engaged follow is stopped into Hold first; the run record is closed."""
        if self._loop is not None:
            await self._flight.run(self._stop_flight())
        if self.camera is not None:
            await asyncio.to_thread(self.camera.stop)
        await asyncio.to_thread(self.vision.stop)
        await asyncio.to_thread(self._flight.stop)
        if self.viz is not None:
            self.viz.stop()

    async def _stop_flight(self) -> None:
        if self.offboard.state is SessionState.ENGAGED:
            with contextlib.suppress(FlightError):
                await asyncio.wait_for(self.offboard.stop("GCS shutting down"), 5.0)
        self.runs.close("GCS shut down")
        await self.runs.closed()  # every summary.json written
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        await self.offboard.close()
        self.truth.close()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.vehicle.close(), 5.0)

    async def _connect_vehicle(self) -> None:
        while True:
            try:
                await self.vehicle.connect()
                self.vehicle_error = None
                self._event("link", f"vehicle connected on {self.settings.connection.mavlink_url}")
                return
            except FlightError as exc:
                self.vehicle_error = str(exc)
                log.warning("vehicle: %s (retrying)", exc)
                await asyncio.sleep(2.0)

    # ------------------------------------------------------------------ vision thread callbacks
    def _on_vision(self, out: VisionOutput) -> None:
        """Runs on the vision thread for every processed frame."""
        self.latest = out
        self._latency_ms = (time.monotonic() - out.frame.received_monotonic) * 1000.0
        tel = self.vehicle.telemetry()  # this frame's one read: the servo and the ground estimate share it
        if self.follow.on_frame(out, tel) is None:
            self.command = VelocityCommand()  # no target: the snapshot must not show a stale command
        if out.track is not None:
            self.run.record_track(out, self._event, self.ground.update(out, tel))
        if self.video_hub.subscribers:
            self.video_hub.publish_threadsafe(video_message(out))

    def _submit(self, cmd: VelocityCommand, stamp: float, view: ViewBounds | None = None) -> None:
        self.command = cmd
        if self.offboard.state is SessionState.ENGAGED:
            try:
                self.offboard.submit(cmd, stamp, view)
            except FlightError as exc:
                self._event("refused", str(exc))

    def _on_vehicle_reboot(self, message: str) -> None:
        """On the flight loop: the vehicle restarted under a live link. An event (the page shows it), and
        an engaged follow stops: the fresh autopilot is not in offboard and knows nothing of it."""
        self._event("reboot", message)
        if self.offboard.state is SessionState.ENGAGED:
            self._tasks.append(asyncio.create_task(self._stop_after_reboot(), name="reboot-disengage"))

    async def _stop_after_reboot(self) -> None:
        with contextlib.suppress(FlightError):
            await self.offboard.stop("vehicle rebooted")

    def _on_truth(self, rec: dict[str, Any]) -> None:
        self.run.record_truth(rec)

    def _on_flight_event(self, ev: FlightEvent) -> None:
        if ev.kind == "setpoint":
            self.run.record_flight_event(ev)
        else:  # _event also writes it to the run's events (once)
            self._event(ev.kind, ev.message)

    def _event(self, kind: str, message: str) -> None:
        self.events.append({"t": time.time(), "kind": kind, "message": message})
        self.run.event(kind, message)

    # ------------------------------------------------------------------ publishing
    async def _publish_loop(self) -> None:
        period = 1.0 / self.publish_hz
        next_dtw = 0.0
        while True:
            t0 = time.monotonic()
            snap = self.snapshot()
            self.state_hub.publish_threadsafe(snap)
            self.run.record_telemetry(self.vehicle.telemetry())
            if self.run.recorder is not None and self.offboard.state is not SessionState.ENGAGED:
                self.runs.close(self.offboard.reason or "disengaged")
            if t0 >= next_dtw and self.run.recorder is not None:
                next_dtw = t0 + 2.0
                self.run.dtw = await asyncio.to_thread(self.run.live_dtw, live_dtw)
            if self.viz is not None:
                self._update_viz()
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))

    def _update_viz(self) -> None:
        rec = self.truth.latest
        tel = self.vehicle.telemetry()
        target = (rec["target"]["n"], rec["target"]["e"], rec["target"]["d"]) if rec else None
        p = tel.position_ned
        est = self.ground.current(time.monotonic())
        estimate = (est.north_m, est.east_m, 0.0) if est is not None else None
        with contextlib.suppress(Exception):
            self.viz.update(
                (p.north_m, p.east_m, p.down_m),
                tel.yaw_deg,
                target,
                camera_pitch_deg=self.settings.flight.camera_pitch_deg,
                estimate_ned=estimate,
            )

    @property
    def view3d_upstream(self) -> str | None:
        """viser's own loopback address (http://host:port), None without a 3D view (server/api/view3d.py)."""
        return self.viz.url if self.viz is not None else None

    def snapshot(self) -> dict[str, Any]:
        """The state every subscriber gets (see server.mission_state.snapshot)."""
        return snapshot(self)

    async def states(self) -> AsyncIterator[dict[str, Any]]:
        async for snap in self.state_hub.subscribe():
            yield snap

    async def frames(self) -> AsyncIterator[tuple[dict[str, Any], bytes]]:
        async for item in self.video_hub.subscribe():
            yield item

    # ------------------------------------------------------------------ operator actions
    async def set_target(self, query: Query, frame: int | None = None) -> None:
        """Queue a query for the next frame, given on video frame `frame` (None: the current one).

        Raises QueryError (bad query) or PipelineError (not ready)."""
        if isinstance(query, Text):
            from server.pipeline.text_query import require_text_backend

            require_text_backend(self.settings.models.clip_dir)
        size = self.vision.frame_size
        if isinstance(query, Click | Box | Text) and size is None:
            raise PipelineError("no video frame yet: a click, box or text query needs the live picture")
        if isinstance(query, Click | Box):
            query.validate(*size)  # type: ignore[misc]  # size is known here
        elif isinstance(query, Text | Template):
            query.validate()
        self.vision.set_queries([query], frame)
        self.ground.reset()  # the new target's ground track starts afresh
        self._event("target", f"new {type(query).__name__.lower()} query")

    async def clear_target(self) -> None:
        self.vision.clear()
        self.ground.reset()
        self._event("target", "target cleared")

    async def flight(self, action: str) -> dict[str, Any]:
        """Run one flight action (on the flight loop). Raises FlightError with the reason when refused."""
        return await self._flight.run(self._flight_action(action))

    async def _flight_action(self, action: str) -> dict[str, Any]:
        if action not in ACTIONS:
            raise FlightError(f"unknown action {action!r}")
        v = self.vehicle
        if action == "hold":
            await self.offboard.stop("operator STOP")
        elif action == "engage":
            await self._engage()
        elif action == "disengage":
            await self.offboard.stop("operator disengage")
        elif action in ("land", "rtl"):
            if self.offboard.state is SessionState.ENGAGED:
                await self.offboard.stop(f"{action} requested")
            await (v.land() if action == "land" else v.return_to_launch())
        elif action == "takeoff":
            await v.takeoff(self.settings.flight.takeoff_alt_m)
        else:
            await (v.arm() if action == "arm" else v.disarm())
        self._event("action", action)
        return {"detail": f"{action} accepted"}

    async def _engage(self) -> None:
        if self.perception == "pipeline":
            tr = self.latest.track if self.latest else None
            if tr is None or tr.state is not TrackStatus.TRACKING:
                raise FlightError("engage refused: no target is being tracked (select one on the video)")
        self.follow.reset()
        await self.offboard.engage()
        self.runs.open({
            "perception": self.perception,
            "settings": self.settings.model_dump(mode="json", exclude={"server": {"token"}}),
        })  # fmt: skip

    # ------------------------------------------------------------------ runs
    def list_runs(self) -> list[dict[str, Any]]:
        return self.runs.list()

    def get_run(self, run_id: str) -> dict[str, Any]:
        return self.runs.get(run_id)

    def replay_run(self, run_id: str) -> dict[str, Any]:
        """Put a recorded run's trajectories (truth, else telemetry for the drone) into the 3D view."""
        paths = self.runs.trajectories(run_id)
        if paths is None:
            return {"id": run_id, "replayed": False, "detail": "the run holds no trajectory"}
        if self.viz is None:
            return {"id": run_id, "replayed": False, "detail": "the 3D view is not running"}
        self.viz.replay(*paths)
        return {"id": run_id, "replayed": True, "points": len(paths[0])}

    async def update_settings(self, patch: dict[str, Any]) -> Settings:
        """Validate and apply a partial settings change (vision + flight) to the running parts."""
        return await self._flight.run(self._apply_settings(patch))

    async def _apply_settings(self, patch: dict[str, Any]) -> Settings:
        merged = self.settings.model_dump()
        for section, values in patch.items():
            merged[section].update(values)
        new = Settings(**merged)  # raises ValidationError: nothing changes
        if self.vision.session is not None:  # every vision field live, or a ValueError (422): nothing changes
            self.vision.session.apply_vision(new.vision)
        self.settings = new
        self.offboard.limits = Limits.from_settings(new.flight)
        self.offboard.geofence = build_geofence(new)
        self.offboard.stale_after_s = new.flight.stale_after_s
        self.offboard.hold_after_s = new.flight.hold_after_s
        self.follow.reconfigure(new)
        self._event("settings", f"settings changed: {sorted(patch)}")
        return new
