"""Headless flights: the steps `tar-gcs fly` and `tar-gcs eval` share.

The simulator runs as a child process: server.experiments.sim_process.SimProcess.

The flight steps drive a started server.mission.Mission through its public actions: wait until the link,
video (and truth) are up, take off, give the query and wait for `tracking`, engage and follow, STOP
(Hold), land and wait for disarm. `approach()` (eval only) flies over the target by the truth stream before
the query, the operator's job of bringing the target into view; scoring starts at engage.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING

from server.experiments.errors import EvalError, FollowEndedError
from server.experiments.mission_like import MissionLike
from server.flight.offboard import SessionState
from server.flight.types import FlightError, NedVelocityCommand
from server.pipeline.errors import PipelineError
from server.pipeline.types import Query, TrackStatus

if TYPE_CHECKING:
    from server.flight.vehicle import Vehicle

Progress = Callable[[str], None]


# ---------------------------------------------------------------------------------------- flight steps
async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.1) -> None:
    """Poll pred() until it holds. Raises EvalError naming `what` on timeout."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise EvalError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        await asyncio.sleep(poll_s)


async def wait_ready(
    mission: MissionLike, progress: Progress, *, truth: bool, timeout_s: float = 60.0
) -> None:
    """Wait for the vehicle link + health, the first video frame, the models (pipeline) and truth."""
    tel = mission.vehicle.telemetry
    await wait_for(lambda: tel().connected and tel().health_ok, timeout_s, "the vehicle link and health")
    await wait_for(lambda: mission.vision.frame_size is not None, timeout_s, "the first video frame")
    if mission.perception == "pipeline":
        await wait_for(mission.vision.models_ready.is_set, timeout_s, "the vision models to load")
        if mission.vision.model_error:
            raise EvalError(mission.vision.model_error)
    if truth:
        await wait_for(lambda: mission.truth.count > 0, timeout_s, "the truth stream")
    assert mission.vision.frame_size is not None  # waited for above
    w, h = mission.vision.frame_size
    progress(f"ready: vehicle connected, video {w}x{h}" + (", truth stream up" if truth else ""))


async def take_off(mission: MissionLike, progress: Progress, timeout_s: float = 60.0) -> None:
    """Arm and take off to settings.flight.takeoff_alt_m; return once near it."""
    alt = mission.settings.flight.takeoff_alt_m
    await mission.flight("arm")
    await mission.flight("takeoff")
    progress(f"armed, taking off to {alt:g} m")
    tel = mission.vehicle.telemetry
    await wait_for(lambda: tel().in_air and tel().relative_alt_m >= alt - 0.3, timeout_s, f"{alt:g} m")
    progress(f"airborne at {tel().relative_alt_m:.1f} m")


async def give_query(mission: MissionLike, query: Query, timeout_s: float = 30.0) -> None:
    """Hand the query to the mission, retrying while the models load. Raises QueryError on a bad query."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            await mission.set_target(query)
            return
        except PipelineError as exc:
            if isinstance(exc, ValueError) or time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


def is_tracking(mission: MissionLike) -> bool:
    out = mission.latest
    return bool(out and out.track and out.track.state is TrackStatus.TRACKING)


class SteadyTracking:
    """Polled: True once the mission has tracked the target without a break for hold_s (as an operator
    waits before engaging: a fresh tracker can still drop a target it locked a few frames ago)."""

    def __init__(self, mission: MissionLike, hold_s: float = 1.0) -> None:
        self.mission, self.hold_s = mission, hold_s
        self._since: float | None = None

    def __call__(self) -> bool:
        now = time.monotonic()
        self._since = (self._since or now) if is_tracking(self.mission) else None
        return self._since is not None and now - self._since >= self.hold_s


async def wait_steady_tracking(mission: MissionLike, hold_s: float = 1.0, timeout_s: float = 30.0) -> None:
    """Wait until SteadyTracking(mission, hold_s) holds.

    Raises:
        EvalError: tracking did not hold for hold_s within timeout_s.
    """
    steady = SteadyTracking(mission, hold_s)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if steady():
            return
        await asyncio.sleep(0.05)
    raise EvalError(f"tracking did not hold for {hold_s:g} s within {timeout_s:g} s")


async def follow(mission: MissionLike, duration_s: float, progress: Progress, every_s: float = 5.0) -> Path:
    """Wait for steady tracking, engage, follow for duration_s, then STOP (Hold). Returns the run folder.

    Raises:
        EvalError: tracking never held steady before engaging.
        FollowEndedError: the follow ended early (watchdog, geofence, link loss, takeover): Hold.
    """
    if getattr(mission, "perception", "pipeline") == "pipeline":  # the oracle servo needs no track
        await wait_steady_tracking(mission)
    await mission.flight("engage")
    rec = mission.run.recorder
    folder = Path(rec.folder) if rec is not None else mission.runs_dir / "unknown"
    progress(f"engaged: following for {duration_s:g} s (run {folder.name})")
    t0 = next_note = time.monotonic()
    while (elapsed := time.monotonic() - t0) < duration_s:
        if mission.offboard.state is not SessionState.ENGAGED:
            raise FollowEndedError(f"follow ended after {elapsed:.1f} s: {mission.offboard.reason}", folder)
        if time.monotonic() >= next_note:
            next_note += every_s
            progress(_status_line(mission, elapsed))
        await asyncio.sleep(0.1)
    await mission.flight("hold")
    progress("STOP: Hold")
    return folder


def _status_line(mission: MissionLike, elapsed: float) -> str:
    snap = mission.snapshot()
    tr, dtw = snap["track"], snap.get("dtw") or {}
    line = f"t+{elapsed:4.0f} s  track {tr['state']:<11} redetections {tr['redetections']}"
    truth = snap.get("truth")
    if truth:
        d = math.dist(truth["drone"][:2], truth["target"][:2])
        line += f"  drone-target {d:.2f} m"
    if dtw.get("mean_m") is not None:
        line += f"  mean DTW {dtw['mean_m']:.2f} m"
    return line


async def land(mission: MissionLike, progress: Progress, timeout_s: float = 90.0) -> None:
    """Land (leaving offboard first) and wait until the vehicle disarms."""
    tel = mission.vehicle.telemetry
    with contextlib.suppress(FlightError):
        if tel().flight_mode == "OFFBOARD" and mission.offboard.state is not SessionState.ENGAGED:
            await mission.vehicle.stop_offboard()  # eval's approach left it in offboard
    await mission.flight("land")
    progress("landing")
    await wait_for(lambda: not tel().armed, timeout_s, "landing and disarm", poll_s=0.2)
    progress("landed and disarmed")


async def land_safely(mission: MissionLike, progress: Progress) -> None:
    """After a failure: land if airborne; never raises (logs what failed through progress)."""
    try:
        if mission.vehicle.telemetry().armed:
            await land(mission, progress)
    except Exception as exc:  # the error that brought us here is what the caller reports
        progress(f"safe landing failed: {exc}")


# ---------------------------------------------------------------------------------------- approach (eval)
async def approach(
    mission: MissionLike, step: Callable[[], Awaitable[bool]], timeout_s: float = 90.0, *, gain: float = 0.8
) -> None:
    """Fly over the target on the truth stream (NED velocity, offboard) until `await step()` is True.

    The command is gain x horizontal offset plus the target's own velocity (finite difference of truth),
    capped at settings.flight.max_horizontal_m_s; heading held. The vehicle stays in offboard on return
    so the mission's engage takes over without a gap, but braked to a hover first (`_settle`).

    Raises:
        EvalError: no truth, or step() never held within timeout_s.
    """
    v, cap = mission.vehicle, mission.settings.flight.max_horizontal_m_s
    yaw = v.telemetry().yaw_deg
    await v.set_velocity_ned(NedVelocityCommand(yaw_deg=yaw))
    await v.start_offboard()
    prev: tuple[float, float, float] | None = None
    ff = (0.0, 0.0)
    deadline = time.monotonic() + timeout_s
    while not await step():
        if time.monotonic() > deadline:
            raise EvalError(f"approach: the target was not acquired within {timeout_s:.0f} s")
        rec = mission.truth.latest
        if rec is None:
            raise EvalError("approach needs the truth stream (none received)")
        tn, te, now = rec["target"]["n"], rec["target"]["e"], time.monotonic()
        if prev is None or now - prev[2] >= 0.5:  # the target's velocity over >= 0.5 s (truth is 30 Hz)
            if prev is not None:
                ff = ((tn - prev[0]) / (now - prev[2]), (te - prev[1]) / (now - prev[2]))
            prev = (tn, te, now)
        vn = gain * (tn - rec["drone"]["n"]) + ff[0]
        ve = gain * (te - rec["drone"]["e"]) + ff[1]
        scale = min(1.0, cap / max(math.hypot(vn, ve), 1e-9))
        await v.set_velocity_ned(NedVelocityCommand(vn * scale, ve * scale, 0.0, yaw))
        await asyncio.sleep(0.05)
    await _settle(v, yaw)


async def _settle(v: Vehicle, yaw: float, speed_m_s: float = 0.15, timeout_s: float = 3.0) -> None:
    """Brake to a hover (an operator engages from a hover; braking tilts the unstabilised camera)."""
    await v.set_velocity_ned(NedVelocityCommand(yaw_deg=yaw))
    for _ in range(int(timeout_s / 0.05)):
        if math.hypot(*v.telemetry().velocity_ned_m_s[:2]) <= speed_m_s:
            return
        await asyncio.sleep(0.05)
