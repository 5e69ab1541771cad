"""Fixtures that fly the simulated PX4 vehicle through the real MAVSDK adapter over real UDP.

`flight` is one SimVehicle (recording every offboard setpoint it receives) and one connected MavsdkVehicle,
shared by a test module; the adapter's asyncio loop runs on a background thread so that module-scoped
tasks survive between tests (`flight.run(coro)` runs a coroutine there).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Coroutine, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavudp.link import free_udp_port
from server.flight.types import NedVelocityCommand, Telemetry
from server.flight.vehicle import MavsdkVehicle
from sim.vehicle import SimVehicle
from tests.sim.conftest import FAST_PARAMS


@dataclass(frozen=True)
class ReceivedSetpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as the simulator received it (t = sim seconds)."""

    t: float
    frame: int
    type_mask: int
    vx: float
    vy: float
    vz: float
    yaw: float
    yaw_rate: float


class RecordingSimVehicle(SimVehicle):
    """The real SimVehicle, also keeping every offboard setpoint it receives."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.setpoints: list[ReceivedSetpoint] = []

    def _on_setpoint(self, msg: mavlink2.MAVLink_message) -> None:
        self.setpoints.append(
            ReceivedSetpoint(
                self.now(), msg.coordinate_frame, msg.type_mask, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate
            )
        )
        super()._on_setpoint(msg)


class LoopThread:
    """An asyncio loop on a daemon thread."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="flight-test-loop", daemon=True)
        self._thread.start()

    def run(self, coro: Coroutine[Any, Any, Any], timeout_s: float = 60.0) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5.0)
        self.loop.close()


@dataclass
class Flight:
    sim: RecordingSimVehicle
    vehicle: MavsdkVehicle
    loop: LoopThread
    port: int
    events: list[Any] = field(default_factory=list)

    def run(self, coro: Coroutine[Any, Any, Any], timeout_s: float = 60.0) -> Any:
        return self.loop.run(coro, timeout_s)

    def wait_for(self, pred: Any, timeout_s: float, what: str) -> Telemetry:
        """Poll the adapter's telemetry until pred(telemetry) holds."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            tel = self.vehicle.telemetry()
            if pred(tel):
                return tel
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; telemetry {self.vehicle.telemetry()}")

    def airborne(self, alt_m: float = 3.0) -> Telemetry:
        """Make sure the vehicle is armed, in the air near alt_m and in HOLD (take off / climb if needed)."""
        v = self.vehicle
        tel = v.telemetry()
        if not tel.in_air:
            self.wait_for(lambda t: t.health_ok and t.connected, 15.0, "health ok")
            self.run(v.arm())
            self.run(v.takeoff(alt_m))
        elif tel.relative_alt_m < alt_m - 1.0:
            self.run(self._climb(alt_m))
        elif tel.flight_mode != "HOLD":
            self.run(v.hold())
        return self.wait_for(
            lambda t: (t.flight_mode, t.landed_state) == ("HOLD", "IN_AIR") and t.relative_alt_m > alt_m - 1,
            15.0,
            "hover in HOLD",
        )

    async def _climb(self, alt_m: float) -> None:
        v = self.vehicle
        await v.set_velocity_ned(NedVelocityCommand(down_m_s=-1.0, yaw_deg=v.telemetry().yaw_deg))
        await v.start_offboard()
        for _ in range(200):
            if v.telemetry().relative_alt_m >= alt_m:
                break
            await asyncio.sleep(0.05)
        await v.stop_offboard()


def start_flight(params: dict[str, float] | None = None, link_timeout_s: float = 3.0) -> Flight:
    port = free_udp_port()
    sim = RecordingSimVehicle(f"udpout:127.0.0.1:{port}", params={**FAST_PARAMS, **(params or {})}).start()
    loop = LoopThread()
    vehicle = MavsdkVehicle(f"udpin://0.0.0.0:{port}", connect_timeout_s=10.0, link_timeout_s=link_timeout_s)
    try:
        loop.run(vehicle.connect())
    except BaseException:
        sim.stop()
        loop.close()
        raise
    return Flight(sim, vehicle, loop, port)


def stop_flight(f: Flight) -> None:
    try:
        f.run(f.vehicle.close(), 10.0)
    finally:
        f.loop.close()
        f.sim.stop()


@pytest.fixture(scope="module")
def flight() -> Iterator[Flight]:
    """A simulated vehicle and a connected MavsdkVehicle, shared by one test module."""
    f = start_flight()
    try:
        yield f
    finally:
        stop_flight(f)
