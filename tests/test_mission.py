"""The mission engine against a real `tar-sim` process: real RTSP, real MAVSDK over UDP, real truth stream.

Perception "oracle" (the servo follows the truth stream's target box; the models still load for the
vision thread). One simulator and one Mission per module; the kill drill runs last because it replaces the
simulated vehicle with a fresh one on the ground.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.evaluation.records import load_run
from server.mission import Mission
from server.viz import Scene3D
from tests.flight.conftest import LoopThread
from tests.sim_process import SimProcess

pytestmark = pytest.mark.slow

RUN_FILES = ("meta.json", "telemetry.csv", "truth.csv", "track.csv", "commands.csv", "events.jsonl",
             "summary.json")  # fmt: skip


@dataclass
class Engine:
    """A Mission on its own event-loop thread, talking to a tar-sim process."""

    sim: SimProcess
    mission: Mission
    loop: LoopThread
    runs: Path

    def run(self, coro: Any, timeout_s: float = 30.0) -> Any:
        return self.loop.run(coro, timeout_s)

    def snap(self) -> dict[str, Any]:
        return self.loop.run(_call(self.mission.snapshot))

    def wait(self, pred: Callable[[dict[str, Any]], bool], timeout_s: float, what: str) -> dict[str, Any]:
        """Poll the snapshot every 50 ms until pred holds; fail with the last snapshot's key parts."""
        end = time.monotonic() + timeout_s
        while True:
            s = self.snap()
            if pred(s):
                return s
            if time.monotonic() > end:
                brief = {k: s[k] for k in ("vehicle", "stream", "offboard")}
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}: {brief}")
            time.sleep(0.05)

    def airborne(self) -> dict[str, Any]:
        """Arm and take off (settings: 6 m) unless already hovering; wait for Hold at altitude."""
        s = self.wait(lambda s: s["vehicle"]["connected"] and s["vehicle"]["health_ok"], 20, "healthy link")
        if not s["vehicle"]["in_air"]:
            self.run(self.mission.flight("arm"))
            self.run(self.mission.flight("takeoff"))

        def hovering(s: dict[str, Any]) -> bool:
            return s["vehicle"]["relative_alt_m"] > 5.5 and s["vehicle"]["flight_mode"] == "HOLD"

        return self.wait(hovering, 20, "hover at 6 m in Hold")


async def _call(fn: Callable[[], Any]) -> Any:
    return fn()


def horizontal_distance(s: dict[str, Any]) -> float:
    """Drone-target distance in the truth stream, m."""
    tr = s["truth"]
    return math.dist(tr["drone"][:2], tr["target"][:2])


@pytest.fixture(scope="module")
def engine(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Engine]:
    runs = tmp_path_factory.mktemp("runs")
    sim = SimProcess("apriltag_sine").start()
    loop = LoopThread()
    mission = Mission(sim.gcs_settings(runs), perception="oracle", viz=False)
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


def _state_rate(e: Engine, seconds: float) -> float:
    async def count() -> int:
        n = 0

        async def consume() -> None:
            nonlocal n
            async for _ in e.mission.states():
                n += 1

        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(consume(), seconds)
        return n

    return e.run(count()) / seconds


def _run_folder(e: Engine, run_id: str) -> Path:
    folder = e.runs / run_id
    assert folder.is_dir(), f"no run folder {folder}"
    return folder


def test_oracle_follow_stop_and_run_record(engine: Engine) -> None:
    e = engine
    e.airborne()
    e.run(e.mission.flight("engage"))
    s = e.wait(lambda s: s["offboard"]["engaged"] and s["run"]["recording"], 5, "engaged and recording")
    run_id = s["run"]["id"]
    start = horizontal_distance(s)
    dists, moving = [], 0
    for _ in range(32):  # 8 s of following
        time.sleep(0.25)
        s = e.snap()
        assert s["offboard"]["engaged"], f"follow stopped: {s['offboard']['reason']}"
        dists.append(horizontal_distance(s))
        cmd = s["offboard"]["command"]
        moving += abs(cmd["forward_m_s"]) + abs(cmd["right_m_s"]) > 0
    assert max(dists) < 3.0, f"the drone lost the target: distances {np.round(dists, 2)}"
    assert np.mean(dists[16:]) < max(1.5, start), f"no closer than at engage ({start:.2f} m): {dists}"
    assert moving > 4, "the servo hardly ever commanded motion"
    dtw = s["dtw"]
    assert dtw is not None, "no live DTW in the snapshot"
    assert dtw["mean_m"] < 3.0, dtw
    assert _state_rate(e, 1.5) >= 10.0

    t0 = time.monotonic()
    e.run(e.mission.flight("hold"))
    s = e.wait(lambda s: s["vehicle"]["flight_mode"] == "HOLD" and not s["offboard"]["engaged"], 3, "Hold")
    assert time.monotonic() - t0 < 3.0
    e.wait(lambda s: not s["run"]["recording"], 3, "run closed")
    drone0 = np.array(e.snap()["truth"]["drone"])
    time.sleep(1.0)
    drift = np.linalg.norm(np.array(e.snap()["truth"]["drone"])[:2] - drone0[:2])
    assert drift < 0.5, f"the drone kept moving {drift:.2f} m in the second after Hold"

    folder = _run_folder(e, run_id)
    assert [f for f in RUN_FILES if not (folder / f).exists()] == []
    run = load_run(folder)
    assert run.summary is not None
    assert run.summary["reason"] == "operator STOP"
    assert math.isfinite(run.summary["mean_dtw_m"])
    for stream in ("telemetry", "truth", "track", "commands"):
        assert len(run.streams[stream]["t"]) > 20, stream
    cmd_t = run.streams["commands"]["t"]
    rate = (len(cmd_t) - 1) / (cmd_t[-1] - cmd_t[0])
    assert rate >= 20.0, f"setpoints at {rate:.1f} Hz"
    messages = [(ev["kind"], ev.get("message")) for ev in run.events]
    assert len(messages) == len(set(messages)), "an event was written twice"

    assert e.mission.replay_run(run_id)["replayed"] is False  # no 3D view in this engine
    scene = Scene3D(port=0)
    try:
        e.mission.viz = scene
        replay = e.mission.replay_run(run_id)
        assert replay["replayed"] is True
        assert replay["points"] == len(run.streams["truth"]["t"])
        assert len(scene._trails["drone"]) > 1
        assert len(scene._trails["target"]) > 1
    finally:
        e.mission.viz = None
        scene.stop()


def test_kill_sim_mid_run_then_recover(engine: Engine) -> None:
    e = engine
    e.airborne()
    e.run(e.mission.flight("engage"))
    s = e.wait(lambda s: s["offboard"]["engaged"] and s["run"]["recording"], 5, "engaged")
    run_id = s["run"]["id"]
    time.sleep(1.0)
    e.sim.kill()
    t_kill = time.time()
    e.wait(lambda s: not s["stream"]["connected"] and not s["vehicle"]["connected"], 6, "both links lost")
    s = e.wait(lambda s: not s["offboard"]["engaged"] and not s["run"]["recording"], 5, "follow stopped")
    assert s["offboard"]["reason"], "stopped without a reason"

    run = load_run(_run_folder(e, run_id))
    assert run.summary is not None, "the interrupted run has no summary"
    c = run.streams["commands"]
    late = c["t"] > t_kill + 0.5  # stale_after_s 0.3 s + one setpoint period + slack
    speed = np.abs(c["forward_m_s"][late]) + np.abs(c["right_m_s"][late]) + np.abs(c["down_m_s"][late])
    assert not np.any(speed > 1e-6), "motion was still commanded after the links died"

    e.sim.start()
    e.wait(lambda s: s["stream"]["connected"] and s["vehicle"]["connected"], 25, "video and link back")
    frame0 = e.snap()["track"]["frame"]
    s = e.wait(lambda s: (s["track"]["frame"] or 0) > (frame0 or 0) + 10, 5, "new frames")
    assert s["stream"]["fps"] > 5.0
    assert s["vehicle"]["health_ok"]
