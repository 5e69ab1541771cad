"""Fixtures that fly the simulated PX4 vehicle over real UDP.

Other test packages can use them with ``from tests.sim.conftest import sim_vehicle  # noqa: F401``.
Parameters: ``@pytest.mark.parametrize("sim_vehicle", [{"COM_OF_LOSS_T": 0.5}], indirect=True)`` adds
PX4 params on top of ``FAST_PARAMS``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest

from mavudp.link import free_udp_port
from sim.vehicle import SimVehicle

# Quicker takeoff/landing than PX4's defaults so each flight test takes seconds.
FAST_PARAMS = {
    "MIS_TAKEOFF_ALT": 2.0,
    "MPC_TKO_SPEED": 3.0,
    "MPC_LAND_SPEED": 2.0,
    "MPC_Z_V_AUTO_DN": 2.0,
    "COM_DISARM_LAND": 0.5,
    "RTL_RETURN_ALT": 4.0,
}


@dataclass(frozen=True)
class SimLink:
    """A running SimVehicle and how a GCS reaches it.

    Attributes:
        vehicle: the simulated vehicle (sending to ``port``).
        port: the UDP port the GCS listens on.
        gcs_url: MAVSDK's URL, ``udpin://0.0.0.0:PORT``.
        pymavlink_url: mavutil's URL, ``udpin:127.0.0.1:PORT``.
        sim_url: the vehicle's own URL, ``udpout:127.0.0.1:PORT``.
    """

    vehicle: SimVehicle
    port: int
    gcs_url: str
    pymavlink_url: str
    sim_url: str


@contextmanager
def running_sim_vehicle(params: dict[str, float] | None = None) -> Iterator[SimLink]:
    """Start a SimVehicle with FAST_PARAMS (+ ``params``) on a free port; stop it afterwards."""
    port = free_udp_port()
    sim_url = f"udpout:127.0.0.1:{port}"
    with SimVehicle(sim_url, params={**FAST_PARAMS, **(params or {})}) as vehicle:
        yield SimLink(vehicle, port, f"udpin://0.0.0.0:{port}", f"udpin:127.0.0.1:{port}", sim_url)


@pytest.fixture
def sim_vehicle(request: pytest.FixtureRequest) -> Iterator[SimLink]:
    """A fresh simulated vehicle per test (params via indirect parametrization)."""
    with running_sim_vehicle(getattr(request, "param", None)) as link:
        yield link


@pytest.fixture(scope="module")
def sim_vehicle_module() -> Iterator[SimLink]:
    """One simulated vehicle shared by a test module (for a sequence of flight steps)."""
    with running_sim_vehicle() as link:
        yield link
