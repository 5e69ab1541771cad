"""A vehicle reboot under a live link: the rules (RebootDetector) and the real thing (SimVehicle restarted
within 0.5 s behind the real MAVSDK adapter, so that the link never times out)."""

from __future__ import annotations

import time

import pytest

from server.flight.reboot import BOOT_BACK_S, RebootDetector
from tests.flight.conftest import RecordingSimVehicle, start_flight, stop_flight
from tests.sim.conftest import FAST_PARAMS


def test_boot_time_going_back_is_a_reboot():
    d = RebootDetector()
    assert d.boot_time(50_000_000) is None
    assert d.boot_time(50_010_000) is None
    assert d.boot_time(50_005_000) is None  # UDP reordering: 5 ms back is not a reboot
    alarm = d.boot_time(int(0.2e6))
    assert alarm is not None
    assert "rebooted" in alarm
    assert d.boot_time(int(0.3e6)) is None  # one alarm per reboot
    assert d.boot_time(0) is None  # "not sent"


def test_disarm_in_the_air_without_a_command_is_an_alarm():
    d = RebootDetector()
    d.armed(True, 0.0)
    d.in_air(True, 10.0)
    alarm = d.armed(False, 10.5)  # in the air half a second ago
    assert alarm is not None
    assert "disarmed in the air without a command" in alarm
    assert d.armed(False, 10.6) is None  # still disarmed: no second alarm


@pytest.mark.parametrize(
    ("asked_at", "landing_at", "disarm_at"),
    [
        (9.0, None, 10.2),  # the GCS asked for it
        (None, None, 12.0),  # on the ground for 2 s (PX4's COM_DISARM_LAND)
        (None, 9.9, 10.1),  # landed and disarmed at once (COM_DISARM_LAND 0)
    ],
)
def test_an_expected_disarm_is_no_alarm(asked_at, landing_at, disarm_at):
    d = RebootDetector()
    d.armed(True, 0.0)
    d.in_air(True, 10.0)
    if asked_at is not None:
        d.disarm_asked(asked_at)
    if landing_at is not None:
        d.landed_state("LANDING", landing_at)
    assert d.armed(False, disarm_at) is None


@pytest.mark.slow
def test_a_sim_restart_under_a_live_link_is_detected_within_2_s():
    f = start_flight(link_timeout_s=3.0)
    try:
        f.airborne(3.0)
        assert f.vehicle.reboots == []
        time.sleep(BOOT_BACK_S + 0.5)  # a boot clock well past the detector's threshold
        f.sim.stop()
        f.sim = RecordingSimVehicle(f"udpout:127.0.0.1:{f.port}", params=FAST_PARAMS).start()
        restarted = time.monotonic()
        while not f.vehicle.reboots and time.monotonic() - restarted < 2.0:
            time.sleep(0.02)
        assert f.vehicle.reboots, "no reboot alarm within 2 s of the restart"
        assert f.vehicle.reboots[0][0] - restarted < 2.0  # the goal
        assert f.vehicle.telemetry().connected  # the link never counted as lost: only the alarm tells
    finally:
        stop_flight(f)
