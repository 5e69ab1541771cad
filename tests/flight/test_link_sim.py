"""Link loss and recovery: the simulated vehicle goes silent, then a vehicle answers on the link again."""

from __future__ import annotations

import time

import pytest

from tests.flight.conftest import RecordingSimVehicle, start_flight, stop_flight
from tests.sim.conftest import FAST_PARAMS

pytestmark = pytest.mark.slow


def test_link_loss_is_detected_and_recovery_noticed() -> None:
    flight = start_flight(link_timeout_s=1.0)
    try:
        flight.wait_for(lambda t: t.connected, 5.0, "link alive")
        url = flight.sim.mavlink_url
        flight.sim.stop()
        t0 = time.monotonic()
        tel = flight.wait_for(lambda t: not t.connected, 5.0, "link lost")
        assert tel.heartbeat_age_s >= 1.0
        assert time.monotonic() - t0 < 3.5  # heartbeats at 1 Hz + 1 s timeout
        time.sleep(0.3)  # the link watcher polls at 10 Hz
        flight.sim = RecordingSimVehicle(url, params=FAST_PARAMS).start()
        flight.wait_for(lambda t: t.connected, 10.0, "link back")
        time.sleep(0.3)
        assert [alive for _, alive in flight.vehicle.link_transitions] == [True, False, True]
        flight.wait_for(lambda t: t.health_ok and t.battery_pct is not None, 10.0, "telemetry flowing again")
    finally:
        stop_flight(flight)
