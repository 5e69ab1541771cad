"""The vehicle: a small async protocol and its MAVSDK 4.x adapter (the only module that imports mavsdk).

MAVSDK 4 is a native binding (no mavsdk_server): `Mavsdk(...).add_any_connection(url)`, then
`first_autopilot(timeout_s)` returns a System or None on timeout. Plugins wrap the System
(`ActionAsync`, `TelemetryAsync`, `OffboardAsync`, `MavlinkDirectAsync`). Every MAVSDK failure becomes our
FlightError with one clear line; the adapter reads only the documented `result` attribute of MAVSDK's errors.

Link health: the adapter listens to the vehicle's raw HEARTBEAT messages; the link counts as alive while the
newest one is younger than `link_timeout_s`. MAVSDK keeps the System when the link drops and resumes its
streams when heartbeats return, so recovery needs no reconnect; the adapter only records the transitions.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, Protocol, runtime_checkable

from server.flight.reboot import RebootDetector
from server.flight.types import FlightError, NedVelocityCommand, PositionNed, Telemetry, VelocityCommand

log = logging.getLogger(__name__)

DEFAULT_URL = "udpin://127.0.0.1:14540"  # loopback: a vehicle elsewhere needs its address set


@runtime_checkable
class Vehicle(Protocol):
    """What the offboard session and the mission need from a drone (units as in server.flight.types)."""

    async def connect(self) -> None: ...
    async def close(self) -> None: ...
    def telemetry(self) -> Telemetry: ...
    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def takeoff(self, alt_m: float) -> None: ...
    async def land(self) -> None: ...
    async def return_to_launch(self) -> None: ...
    async def hold(self) -> None: ...
    async def start_offboard(self) -> None: ...
    async def stop_offboard(self) -> None: ...
    async def set_velocity_body(self, command: VelocityCommand) -> None: ...
    async def set_velocity_ned(self, command: NedVelocityCommand) -> None: ...


def _describe(exc: BaseException) -> str:
    """One line for a MAVSDK error: the result enum's name when the error carries one."""
    result = getattr(exc, "result", None)
    name = getattr(result, "name", None)
    return str(name) if name else (str(exc) or type(exc).__name__)


class MavsdkVehicle:
    """A PX4 drone through MAVSDK 4.x.

    Args:
        url: MAVSDK connection URL, e.g. "udpin://0.0.0.0:14540" (listen) or "udpout://host:port".
        connect_timeout_s: how long `connect()` waits for an autopilot's heartbeat.
        link_timeout_s: heartbeat age after which the link counts as lost.
        command_timeout_s: how long one command (arm, takeoff, offboard start ...) may take.
        on_link_change: optional callback(alive: bool) on each link loss / recovery.
        on_reboot: optional callback(message) when the vehicle rebooted under a live link (server.flight.
            reboot: its boot time went back, or it disarmed in the air without a command); called on the
            adapter's event loop. `reboots` keeps every (monotonic time, message).
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        connect_timeout_s: float = 10.0,
        *,
        link_timeout_s: float = 3.0,
        command_timeout_s: float = 5.0,
        on_link_change: Callable[[bool], None] | None = None,
        on_reboot: Callable[[str], None] | None = None,
    ) -> None:
        self.url = url
        self.connect_timeout_s = connect_timeout_s
        self.link_timeout_s = link_timeout_s
        self.command_timeout_s = command_timeout_s
        self._on_link_change = on_link_change
        self._mavsdk: Any = None
        self._system: Any = None
        self._action: Any = None
        self._offboard: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._state: dict[str, Any] = {}
        self._last_heartbeat = -math.inf
        self._link_alive = False
        self.link_transitions: list[tuple[float, bool]] = []
        self._on_reboot = on_reboot
        self._reboot = RebootDetector()
        self.reboots: list[tuple[float, str]] = []

    # ------------------------------------------------------------------ lifecycle
    async def connect(self) -> None:
        """Open the link and wait for an autopilot; start the telemetry streams.

        Raises:
            FlightError: the URL cannot be opened, or no autopilot was heard within connect_timeout_s.
        """
        if self._system is not None:
            return
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        try:
            await asyncio.wait_for(self._mavsdk.add_any_connection(self.url), self.connect_timeout_s)
            system = await asyncio.wait_for(
                self._mavsdk.first_autopilot(timeout_s=self.connect_timeout_s), self.connect_timeout_s + 2.0
            )
        except (MavsdkError, TimeoutError) as exc:
            self._destroy()
            raise FlightError(f"cannot connect to {self.url}: {_describe(exc)}") from exc
        if system is None:
            self._destroy()
            raise FlightError(f"no vehicle heard on {self.url} within {self.connect_timeout_s:g} s")
        self._system = system
        await self._make_plugins()
        self._start_streams()

    async def _make_plugins(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._action = ActionAsync(self._system)
        self._offboard = OffboardAsync(self._system)
        self._telemetry = TelemetryAsync(self._system)
        self._direct = MavlinkDirectAsync(self._system)
        self._sysid = await self._system.get_system_id()

    async def close(self) -> None:
        """Stop the streams and release MAVSDK (safe to call twice)."""
        tasks, self._tasks = self._tasks, []
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._system = None
        self._destroy()

    def _destroy(self) -> None:
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None

    # ------------------------------------------------------------------ telemetry
    def _start_streams(self) -> None:
        t = self._telemetry
        streams: dict[str, tuple[Callable[[], AsyncIterator[Any]], Callable[[Any], None]]] = {
            "heartbeat": (lambda: self._direct.subscribe_message("HEARTBEAT"), self._on_heartbeat),
            "position_velocity_ned": (t.subscribe_position_velocity_ned, self._on_pv),
            "attitude": (t.subscribe_attitude_euler, self._on_attitude),
            "armed": (t.subscribe_armed, self._on_armed),
            "in_air": (t.subscribe_in_air, self._on_in_air),
            "landed_state": (t.subscribe_landed_state, self._on_landed_state),
            "flight_mode": (t.subscribe_flight_mode, lambda v: self._put(flight_mode=v.name)),
            "health": (t.subscribe_health, self._on_health),
            "battery": (t.subscribe_battery, self._on_battery),
            "gps_info": (t.subscribe_gps_info, self._on_gps),
            "position": (t.subscribe_position, self._on_position),
        }
        self._tasks = [
            asyncio.create_task(self._follow(name, gen, apply), name=f"telemetry-{name}")
            for name, (gen, apply) in streams.items()
        ]
        self._tasks.append(asyncio.create_task(self._watch_link(), name="telemetry-link"))

    async def _follow(
        self, name: str, subscribe: Callable[[], AsyncIterator[Any]], apply: Callable[[Any], None]
    ) -> None:
        """Copy one MAVSDK stream into the state; resubscribe after an error."""
        while True:
            try:
                async for item in subscribe():
                    apply(item)
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.warning("telemetry stream %s failed (%s); resubscribing", name, _describe(exc))
            await asyncio.sleep(1.0)

    def _put(self, **values: Any) -> None:
        self._state.update(values)
        self._state["t_monotonic"] = time.monotonic()

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.system_id == self._sysid:
            self._last_heartbeat = time.monotonic()

    def _on_pv(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        self._put(
            position_ned=PositionNed(p.north_m, p.east_m, p.down_m),
            velocity_ned_m_s=(v.north_m_s, v.east_m_s, v.down_m_s),
        )

    def _on_attitude(self, e: Any) -> None:
        self._put(roll_deg=e.roll_deg, pitch_deg=e.pitch_deg, yaw_deg=e.yaw_deg)
        self._alarm(self._reboot.boot_time(int(getattr(e, "timestamp_us", 0) or 0)))

    def _on_armed(self, value: Any) -> None:
        self._put(armed=bool(value))
        self._alarm(self._reboot.armed(bool(value), time.monotonic()))

    def _on_in_air(self, value: Any) -> None:
        self._put(in_air=bool(value))
        self._reboot.in_air(bool(value), time.monotonic())

    def _on_landed_state(self, value: Any) -> None:
        self._put(landed_state=value.name)
        self._reboot.landed_state(value.name, time.monotonic())

    def _alarm(self, message: str | None) -> None:
        if message is None:
            return
        self.reboots.append((time.monotonic(), message))
        log.error("%s", message)
        if self._on_reboot is not None:
            self._on_reboot(message)

    def _on_health(self, h: Any) -> None:
        self._put(
            health_ok=bool(h.is_armable and h.is_local_position_ok),
            local_position_ok=bool(h.is_local_position_ok),
            home_ok=bool(h.is_home_position_ok),
        )

    def _on_battery(self, b: Any) -> None:
        pct = b.remaining_percent
        volt = b.voltage_v
        self._put(
            battery_pct=pct if math.isfinite(pct) else None,
            battery_voltage_v=volt if math.isfinite(volt) else None,
        )

    def _on_position(self, v: Any) -> None:
        where = (v.latitude_deg, v.longitude_deg, v.absolute_altitude_m)
        self._put(relative_alt_m=v.relative_altitude_m,
                  global_position=where if all(math.isfinite(x) for x in where) else None)  # fmt: skip

    def _on_gps(self, g: Any) -> None:
        self._put(gps_fix=g.fix_type.name, gps_satellites=int(g.num_satellites))

    async def _watch_link(self) -> None:
        """Record link loss (no heartbeat for link_timeout_s) and recovery."""
        while True:
            alive = self._heartbeat_age() < self.link_timeout_s
            if alive != self._link_alive:
                self._link_alive = alive
                self.link_transitions.append((time.monotonic(), alive))
                log.warning("vehicle link %s", "alive" if alive else "LOST (no heartbeat)")
                if self._on_link_change is not None:
                    self._on_link_change(alive)
            await asyncio.sleep(0.1)

    def _heartbeat_age(self) -> float:
        return time.monotonic() - self._last_heartbeat

    def telemetry(self) -> Telemetry:
        """The newest value of every stream as one snapshot (defaults before the first message)."""
        age = self._heartbeat_age()
        return Telemetry(connected=age < self.link_timeout_s, heartbeat_age_s=age, **self._state)

    # ------------------------------------------------------------------ commands
    async def _call(self, what: str, make: Callable[[], Awaitable[Any]]) -> Any:
        if self._system is None:
            raise FlightError(f"{what}: not connected (call connect() first)")
        from mavsdk.asyncio import MavsdkError

        try:
            return await asyncio.wait_for(make(), self.command_timeout_s)
        except TimeoutError as exc:
            raise FlightError(
                f"{what}: no answer from the vehicle within {self.command_timeout_s:g} s"
            ) from exc
        except MavsdkError as exc:
            raise FlightError(f"{what} refused: {_describe(exc)}") from exc

    async def arm(self) -> None:
        await self._call("arm", lambda: self._action.arm())

    async def disarm(self) -> None:
        self._reboot.disarm_asked(time.monotonic())
        await self._call("disarm", lambda: self._action.disarm())

    async def takeoff(self, alt_m: float) -> None:
        """Climb to alt_m above home (sets PX4's MIS_TAKEOFF_ALT first), then hover."""
        if not (math.isfinite(alt_m) and alt_m > 0.0):
            raise FlightError(f"refusing takeoff altitude {alt_m!r} m")
        await self._call("set takeoff altitude", lambda: self._action.set_takeoff_altitude(float(alt_m)))
        await self._call("takeoff", lambda: self._action.takeoff())

    async def land(self) -> None:
        await self._call("land", lambda: self._action.land())

    async def return_to_launch(self) -> None:
        await self._call("return to launch", lambda: self._action.return_to_launch())

    async def hold(self) -> None:
        await self._call("hold", lambda: self._action.hold())

    async def start_offboard(self) -> None:
        """Switch to OFFBOARD (a setpoint must have been sent first, as PX4 requires)."""
        await self._call("offboard start", lambda: self._offboard.start())

    async def stop_offboard(self) -> None:
        """Leave OFFBOARD: MAVSDK stops resending setpoints and puts the vehicle in Hold."""
        await self._call("offboard stop", lambda: self._offboard.stop())

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        """Send a body-FRD velocity + yaw-rate setpoint (MAVSDK then resends it at 20 Hz)."""
        command.validate()
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed

        sp = VelocityBodyYawspeed(
            command.forward_m_s, command.right_m_s, command.down_m_s, command.yawspeed_deg_s
        )
        await self._call("velocity body setpoint", lambda: self._offboard.set_velocity_body(sp))

    async def set_velocity_ned(self, command: NedVelocityCommand) -> None:
        """Send a local-NED velocity + yaw setpoint."""
        command.validate()
        from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

        sp = VelocityNedYaw(command.north_m_s, command.east_m_s, command.down_m_s, command.yaw_deg)
        await self._call("velocity NED setpoint", lambda: self._offboard.set_velocity_ned(sp))
