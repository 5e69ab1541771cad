"""Issue 17's drills against a real `tar-gcs serve` and a real `tar-sim`: a picture bomb while the station
runs, a target cleared while it is being acquired, the simulator frozen (SIGSTOP) and resumed."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from tests.api.test_hardening import png_header_only
from tests.sim_process import GcsProcess, SimProcess
from tests.test_server_e2e import SLOW_TARGET, status, wait_status

pytestmark = pytest.mark.slow
TOKEN = "hardening-token"


@pytest.fixture(scope="module")
def sim() -> Iterator[SimProcess]:
    with SimProcess("apriltag_sine", overrides=SLOW_TARGET) as s:
        yield s


@pytest.fixture(scope="module")
def gcs(sim: SimProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[GcsProcess]:
    with GcsProcess(sim.gcs_config(tmp_path_factory.mktemp("gcs")), TOKEN) as g:
        wait_status(g, lambda s: s["stream"]["connected"] and s["track"]["models_ready"], 60, "video, models")
        yield g


def test_a_picture_bomb_is_refused_while_status_keeps_answering(gcs: GcsProcess) -> None:
    worst = [0.0]
    done = threading.Event()

    def poll() -> None:
        while not done.is_set():
            t0 = time.monotonic()
            status(gcs)
            worst[0] = max(worst[0], time.monotonic() - t0)
            time.sleep(0.05)

    poller = threading.Thread(target=poll)
    poller.start()
    try:
        t0 = time.monotonic()
        r = httpx.post(
            gcs.url + "/api/target/template",
            files={"image": ("bomb.png", png_header_only(20_000, 20_000), "image/png")},
            headers=gcs.headers,
            timeout=30.0,
        )
        answered = time.monotonic() - t0
    finally:
        done.set()
        poller.join()
    assert r.status_code == 413
    assert answered < 0.5  # the goal
    # /api/status kept answering: a decode on the event loop held it 4.5-4.9 s. (The 0.3 s goal is
    # bench_uploads.py's to measure: the station's own threads delayed one answer 0.4 s at load 13.)
    assert worst[0] < 1.0
    assert status(gcs)["track"]["state"] == "idle"


def test_clearing_the_target_drops_an_acquisition_in_flight(gcs: GcsProcess) -> None:
    s = status(gcs)
    w, h = s["stream"]["width"], s["stream"]["height"]
    box = {"box": [w * 0.4, h * 0.4, w * 0.6, h * 0.6]}
    assert httpx.post(gcs.url + "/api/target/box", json=box, headers=gcs.headers).status_code == 200
    # taken into work (acquiring, or tracked at once while its descriptors are computed: "confirming")
    wait_status(gcs, lambda s: s["track"]["state"] != "idle", 2.0, "the query taken")
    assert httpx.delete(gcs.url + "/api/target", headers=gcs.headers).status_code == 200
    end = time.monotonic() + 5.0  # the models' work on it takes ~1-2 s here: its result must be dropped
    while time.monotonic() < end:
        assert status(gcs)["track"]["state"] == "idle"
        time.sleep(0.1)


def test_a_frozen_video_is_stale_within_1_5_s(sim: SimProcess, gcs: GcsProcess) -> None:
    wait_status(gcs, lambda s: not s["stream"]["stale"], 10, "live video")
    assert sim.proc is not None
    sim.proc.send_signal(signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        s = wait_status(gcs, lambda s: s["stream"]["stale"], 1.5, "stream.stale")
        assert not s["stream"]["connected"]
        assert s["stream"]["fps"] == 0.0
        assert time.monotonic() - frozen < 1.5 + 0.2  # the goal, plus one status poll
    finally:
        sim.proc.send_signal(signal.SIGCONT)
    wait_status(gcs, lambda s: not s["stream"]["stale"] and s["stream"]["connected"], 15, "video back")
