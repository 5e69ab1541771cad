"""A vehicle reboot mid-follow through the whole mission: `tar-sim` killed and started again at once (real
MAVSDK over UDP). The GCS must say so (a "reboot" event in the snapshot, which the page shows) and stop
the follow, within 2 s of the new vehicle's first messages."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from server.mission import Mission
from tests.flight.conftest import LoopThread
from tests.sim_process import SimProcess
from tests.test_mission import Engine

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    runs = tmp_path_factory.mktemp("runs")
    sim = SimProcess("apriltag_sine").start()
    loop = LoopThread()
    # a link timeout longer than the restart: the link never counts as lost, only the reboot tells
    mission = Mission(sim.gcs_settings(runs, flight={"link_timeout_s": 10.0}), perception="oracle", viz=False)
    e = Engine(sim, mission, loop, runs)
    try:
        loop.run(mission.start())
        e.wait(lambda s: s["stream"]["connected"] and s["truth"] is not None, 20, "video and truth")
        yield e
    finally:
        try:
            loop.run(mission.stop(), 30)
        finally:
            loop.close()
            sim.close()


def test_a_reboot_mid_follow_is_an_event_and_disengages(engine: Engine) -> None:
    e = engine
    e.airborne()
    e.run(e.mission.flight("engage"))
    e.wait(lambda s: s["offboard"]["engaged"], 5, "engaged")
    e.sim.kill()
    e.sim.start()  # returns once the new simulator is up (its truth line printed)
    back = time.monotonic()
    s = e.wait(lambda s: any(ev["kind"] == "reboot" for ev in s["events"]), 2.0, "a reboot event")
    assert s["vehicle"]["connected"], "the link counted as lost: this drill tests a quick restart"
    e.wait(lambda s: not s["offboard"]["engaged"], 2.0 - (time.monotonic() - back), "offboard disengaged")
