"""A fake Vehicle for unit tests of the offboard session (the real one is tested against the simulator)."""

from __future__ import annotations

import dataclasses

from server.flight.types import FlightError, NedVelocityCommand, Telemetry, VelocityCommand


class FakeVehicle:
    """Records commands; telemetry is a settable snapshot; `fail` names commands that raise FlightError."""

    def __init__(self, **telemetry: object) -> None:
        base = {"connected": True, "armed": True, "in_air": True, "health_ok": True, "flight_mode": "HOLD"}
        base.update(telemetry)
        self.tel = Telemetry(**base)  # type: ignore[arg-type]
        self.sent: list[VelocityCommand] = []
        self.calls: list[str] = []
        self.fail: set[str] = set()

    def set(self, **changes: object) -> None:
        self.tel = dataclasses.replace(self.tel, **changes)  # type: ignore[arg-type]

    def telemetry(self) -> Telemetry:
        return self.tel

    async def _do(self, name: str) -> None:
        self.calls.append(name)
        if name in self.fail:
            raise FlightError(f"{name} refused: COMMAND_DENIED")

    async def connect(self) -> None:
        await self._do("connect")

    async def close(self) -> None:
        await self._do("close")

    async def arm(self) -> None:
        await self._do("arm")

    async def disarm(self) -> None:
        await self._do("disarm")

    async def takeoff(self, alt_m: float) -> None:
        await self._do("takeoff")

    async def land(self) -> None:
        await self._do("land")

    async def return_to_launch(self) -> None:
        await self._do("return_to_launch")

    async def hold(self) -> None:
        await self._do("hold")
        self.set(flight_mode="HOLD")

    async def start_offboard(self) -> None:
        await self._do("start_offboard")
        self.set(flight_mode="OFFBOARD")

    async def stop_offboard(self) -> None:
        await self._do("stop_offboard")
        self.set(flight_mode="HOLD")

    async def set_velocity_body(self, command: VelocityCommand) -> None:
        command.validate()
        await self._do("set_velocity_body")
        self.sent.append(command)

    async def set_velocity_ned(self, command: NedVelocityCommand) -> None:
        command.validate()
        await self._do("set_velocity_ned")
