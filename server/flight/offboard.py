"""The offboard session: a setpoint stream with a watchdog, limits, a geofence and a STOP that always works.

PX4's rules written into code: a zero setpoint goes out before `offboard.start()`; setpoints are resent at
`rate_hz` (>= 20 Hz) from the latest command by the session's own task, independent of the vision rate.
MAVSDK itself repeats the last setpoint at 20 Hz, so PX4's offboard-loss failsafe never sees a stalled vision
pipeline: the session's watchdog commands zero velocity once the newest target data is older than
`stale_after_s` and puts the vehicle in Hold after `hold_after_s`.

Each tick: (1) a flight mode other than OFFBOARD (a pilot or another GCS took over) disengages without
touching the mode; (2) a lost link or a fence breach stops and holds; (3) the watchdog; (4) clamps on speed,
then the geofence's braking cut, then the rate-of-change (acceleration) limits (tightened per direction by the
view caps given with the command, server.flight.view_keeping), then send. Watchdog and STOP
zeros skip the acceleration limits: stopping is never slowed down by the GCS (the vehicle brakes with its own
limits). Every setpoint and state change is logged in a ring buffer and passed to an optional callback.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

from server.flight.geofence import Geofence, body_to_ned, ned_to_body
from server.flight.types import ZERO_VELOCITY, FlightError, Telemetry, VelocityCommand
from server.flight.vehicle import Vehicle
from server.flight.view_keeping import ViewBounds

if TYPE_CHECKING:
    from server.flight.settings import FlightSettings

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Limits:
    """Speed caps (body frame) and caps on their rates of change."""

    max_horizontal_m_s: float = 2.0
    max_vertical_m_s: float = 1.0
    max_yawspeed_deg_s: float = 45.0
    max_horizontal_accel_m_s2: float = 2.0
    max_vertical_accel_m_s2: float = 1.0
    max_yaw_accel_deg_s2: float = 90.0

    @classmethod
    def from_settings(cls, s: FlightSettings) -> Limits:
        return cls(
            s.max_horizontal_m_s,
            s.max_vertical_m_s,
            s.max_yawspeed_deg_s,
            s.max_horizontal_accel_m_s2,
            s.max_vertical_accel_m_s2,
            s.max_yaw_accel_deg_s2,
        )

    def clamp(self, c: VelocityCommand) -> VelocityCommand:
        """Cap the horizontal speed (keeping its direction), the vertical speed and the yaw rate."""
        h = c.horizontal_m_s
        k = self.max_horizontal_m_s / h if h > self.max_horizontal_m_s else 1.0
        return VelocityCommand(
            c.forward_m_s * k,
            c.right_m_s * k,
            _clip(c.down_m_s, self.max_vertical_m_s),
            _clip(c.yawspeed_deg_s, self.max_yawspeed_deg_s),
        )

    def ramp(
        self, prev: VelocityCommand, want: VelocityCommand, dt: float, view: ViewBounds | None = None
    ) -> VelocityCommand:
        """Move from prev towards want by at most the acceleration limits over dt seconds.

        `view` (server.flight.view_keeping) caps the horizontal change further, per body direction, so the
        tilt keeps the target in the camera's view.
        """
        df, dr = want.forward_m_s - prev.forward_m_s, want.right_m_s - prev.right_m_s
        step = math.hypot(df, dr)
        k = min(1.0, self.max_horizontal_accel_m_s2 * dt / step) if step > 0 else 1.0
        df, dr = df * k, dr * k
        if view is not None:
            df = min(max(df, -view.backward_m_s2 * dt), view.forward_m_s2 * dt)
            dr = min(max(dr, -view.left_m_s2 * dt), view.right_m_s2 * dt)
        return VelocityCommand(
            prev.forward_m_s + df,
            prev.right_m_s + dr,
            prev.down_m_s + _clip(want.down_m_s - prev.down_m_s, self.max_vertical_accel_m_s2 * dt),
            prev.yawspeed_deg_s
            + _clip(want.yawspeed_deg_s - prev.yawspeed_deg_s, self.max_yaw_accel_deg_s2 * dt),
        )


def _clip(v: float, limit: float) -> float:
    return max(-limit, min(limit, v))


class SessionState(StrEnum):
    IDLE = "idle"  # not streaming (never engaged, or disengaged by a mode change)
    ENGAGED = "engaged"  # streaming setpoints in OFFBOARD
    STOPPED = "stopped"  # stopped into Hold (STOP, watchdog, geofence, link loss)


@dataclass(frozen=True)
class FlightEvent:
    """One log record. kind: "setpoint", "state", "watchdog", "geofence", "refused" or "error"."""

    t: float
    kind: str
    message: str
    command: VelocityCommand | None = None
    data: dict[str, float] = field(default_factory=dict)


class OffboardSession:
    """Streams body velocity setpoints to a Vehicle with the GCS's safety rules.

    Args:
        vehicle: a connected Vehicle.
        limits: speed and acceleration caps.
        geofence: optional fence (None disables it).
        rate_hz: setpoint stream rate (>= 20).
        stale_after_s: target data older than this -> zero velocity.
        hold_after_s: target data older than this -> Hold (session stops).
        mode_grace_s: how long after engage a non-OFFBOARD mode is tolerated (telemetry lags up to 1 s).
        on_event: callback(FlightEvent) for each log record (e.g. the mission's recorder).
        log_size: ring buffer length.
        clock: time source, seconds (time.monotonic; stamps given to submit() use the same clock).
    """

    def __init__(
        self,
        vehicle: Vehicle,
        limits: Limits | None = None,
        *,
        geofence: Geofence | None = None,
        rate_hz: float = 25.0,
        stale_after_s: float = 0.3,
        hold_after_s: float = 3.0,
        mode_grace_s: float = 2.5,
        on_event: Callable[[FlightEvent], None] | None = None,
        log_size: int = 5000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if rate_hz < 20.0:
            raise ValueError(f"setpoint rate {rate_hz} Hz is below the 20 Hz minimum")
        self.vehicle = vehicle
        self.limits = limits or Limits()
        self.geofence = geofence
        self.period_s = 1.0 / rate_hz
        self.stale_after_s = stale_after_s
        self.hold_after_s = hold_after_s
        self.mode_grace_s = mode_grace_s
        self._on_event = on_event
        self.log: deque[FlightEvent] = deque(maxlen=log_size)
        self._clock = clock
        self._state = SessionState.IDLE
        self._task: asyncio.Task[None] | None = None
        self._command = ZERO_VELOCITY
        self._view: ViewBounds | None = None
        self._stamp = -math.inf
        self._arrived = -math.inf  # clock when the newest target data reached submit()
        self._sent = ZERO_VELOCITY
        self._sent_t = -math.inf
        self._engaged_t = -math.inf
        self._seen_offboard = False
        self.reason = ""

    @property
    def state(self) -> SessionState:
        return self._state

    @property
    def last_sent(self) -> VelocityCommand:
        return self._sent

    def data_age_s(self) -> float | None:
        """Seconds since the frame of the newest target data (session clock), while engaged; else None."""
        return self._clock() - self._stamp if self._state is SessionState.ENGAGED else None

    @property
    def stale(self) -> bool:
        """Engaged on target data older than stale_after_s: the stream sends zero velocity (the watchdog)."""
        age = self.data_age_s()
        return age is not None and age > self.stale_after_s

    def _event(self, kind: str, message: str, command: VelocityCommand | None = None, **data: float) -> None:
        ev = FlightEvent(self._clock(), kind, message, command, data)
        self.log.append(ev)
        if kind != "setpoint":
            log.info("offboard %s: %s", kind, message)
        if self._on_event is not None:
            self._on_event(ev)

    def _set_state(self, state: SessionState, reason: str) -> None:
        self._state, self.reason = state, reason
        self._event("state", f"{state.value}: {reason}")

    # ------------------------------------------------------------------ operator API
    def check_engage(self, tel: Telemetry) -> str | None:
        """Why engaging is refused now (one line), or None when it is allowed."""
        if self._state is SessionState.ENGAGED:
            return "already engaged"
        for ok, why in (
            (tel.connected, "no link to the vehicle"),
            (tel.armed, "vehicle is not armed"),
            (tel.in_air, "vehicle is not in the air"),
            (tel.health_ok, "vehicle health checks fail"),
        ):
            if not ok:
                return why
        breach = self.geofence.breach(tel.position_ned) if self.geofence else None
        return f"outside the geofence: {breach}" if breach else None

    async def engage(self) -> None:
        """Enter OFFBOARD and start streaming (zero until the first submit()).

        Raises:
            FlightError: refused (not armed / not in air / unhealthy / outside the fence) or the vehicle
                rejected offboard.
        """
        why = self.check_engage(self.vehicle.telemetry())
        if why:
            self._event("refused", f"engage refused: {why}")
            raise FlightError(f"engage refused: {why}")
        self._command, self._stamp = ZERO_VELOCITY, self._clock()
        try:
            await self._send(ZERO_VELOCITY)  # PX4 refuses offboard without a recent setpoint
            await self.vehicle.start_offboard()
        except FlightError as exc:
            self._event("error", f"engage failed: {exc}")
            raise
        self._engaged_t, self._seen_offboard = self._clock(), False
        self._set_state(SessionState.ENGAGED, "operator engaged")
        self._task = asyncio.create_task(self._run(), name="offboard-stream")

    def submit(
        self, command: VelocityCommand, stamp: float | None = None, view: ViewBounds | None = None
    ) -> None:
        """Set the newest command; stamp = time of the target data it came from (session clock); view =
        acceleration caps that keep the target in the camera's view (None: only the Limits).

        Raises:
            FlightError: the command or stamp is NaN/inf (refused, never sent).
        """
        if not command.is_finite() or (stamp is not None and not math.isfinite(stamp)):
            self._event("refused", f"refused non-finite command {command} (stamp {stamp})")
            raise FlightError(f"refusing non-finite velocity command {command}")
        self._command, self._view = command, view
        self._stamp = self._clock() if stamp is None else stamp
        self._arrived = self._clock()

    async def stop(self, reason: str = "operator STOP") -> None:
        """Stop streaming and put the vehicle in Hold. Works in any state, even if the stream task died.

        Raises:
            FlightError: the vehicle accepted neither offboard stop nor Hold (the session is stopped anyway).
        """
        self._set_state(SessionState.STOPPED, reason)
        task, self._task = self._task, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(asyncio.shield(asyncio.gather(task, return_exceptions=True)), 1.0)
        await self._to_hold(reason)

    async def close(self) -> None:
        """Stop the stream task without commanding the vehicle (for shutdown)."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    # ------------------------------------------------------------------ internals
    async def _to_hold(self, reason: str) -> None:
        with contextlib.suppress(FlightError):
            await self._send(ZERO_VELOCITY, note=f"zero before Hold ({reason})")
        errors = []
        for what, cmd in (("offboard stop", self.vehicle.stop_offboard), ("hold", self.vehicle.hold)):
            try:
                await cmd()
                self._event("state", f"vehicle commanded to Hold via {what} ({reason})")
                return
            except FlightError as exc:
                errors.append(str(exc))
                self._event("error", f"{what} failed: {exc}")
        raise FlightError(f"stop: vehicle did not accept Hold: {'; '.join(errors)}")

    async def _send(self, cmd: VelocityCommand, note: str = "") -> None:
        cmd.validate()
        await self.vehicle.set_velocity_body(cmd)
        self._sent, self._sent_t = cmd, self._clock()
        self._event("setpoint", note or "setpoint", cmd)

    async def _run(self) -> None:
        next_t = self._clock()
        try:
            while self._state is SessionState.ENGAGED:
                await self._tick()
                next_t += self.period_s
                delay = next_t - self._clock()
                if delay < 0.0:
                    next_t, delay = self._clock(), 0.0
                await asyncio.sleep(delay)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the stream must never die silently
            self._event("error", f"setpoint stream failed: {exc}")
            await self._halt(f"setpoint stream failed: {exc}")

    async def _halt(self, reason: str) -> None:
        """Stop from inside the stream task: state STOPPED, zero, Hold."""
        self._set_state(SessionState.STOPPED, reason)
        self._task = None
        try:
            await self._to_hold(reason)
        except FlightError as exc:
            self._event("error", str(exc))

    async def _tick(self) -> None:
        tel, now = self.vehicle.telemetry(), self._clock()
        if tel.flight_mode == "OFFBOARD":
            self._seen_offboard = True
        elif self._seen_offboard or now - self._engaged_t > self.mode_grace_s:
            self._set_state(
                SessionState.IDLE, f"flight mode changed to {tel.flight_mode} by another controller"
            )
            with contextlib.suppress(FlightError):
                await self._send(ZERO_VELOCITY, note="zero after takeover")  # MAVSDK keeps resending this
            return
        if not tel.connected:
            return await self._halt("link to the vehicle lost")
        breach = self.geofence.breach(tel.position_ned) if self.geofence else None
        if breach:
            self._event("geofence", f"geofence crossed: {breach}")
            return await self._halt(f"geofence crossed: {breach}")
        age = now - self._stamp
        if age > self.hold_after_s:
            self._event("watchdog", f"target data {age:.2f} s old: Hold")
            return await self._halt(f"watchdog: no target data for {age:.1f} s")
        if age > self.stale_after_s:
            if self._sent != ZERO_VELOCITY:
                came = self._arrived - self._stamp  # the pipeline's latency: frame received -> here
                self._event(
                    "watchdog",
                    f"target data {age:.2f} s old: zero velocity (it reached the setpoint stream "
                    f"{came:.2f} s after its frame, {now - self._arrived:.2f} s ago)",
                    age_s=age,
                )
            return await self._send(ZERO_VELOCITY, note="watchdog zero")
        await self._send(self._shape(self._command, tel, now))

    def _shape(self, cmd: VelocityCommand, tel: Telemetry, now: float) -> VelocityCommand:
        """Clamp, geofence cut, acceleration limits (with the view caps unless the fence cut the command)."""
        want, view = self.limits.clamp(cmd), self._view
        if self.geofence is not None:
            v = body_to_ned(want, tel.yaw_deg)
            cut = self.geofence.limit(tel.position_ned, v)
            if any(abs(a - b) > 1e-9 for a, b in zip(cut, v, strict=True)):
                self._event("geofence", "outward command cut at the fence", want)
                view = None  # braking at the fence must not wait for the camera's view
            want = ned_to_body(cut, tel.yaw_deg, want.yawspeed_deg_s)
        dt = min(max(now - self._sent_t, 0.0), 2.0 * self.period_s)
        return self.limits.clamp(self.limits.ramp(self._sent, want, dt, view))
