"""End to end through the real parts: `tar-sim` + `tar-gcs serve` as processes, the page in Debian's Chromium.

The operator's whole job, by mouse on the live page: wait for the link and the video, arm and take off
through the confirm element, draw a box around the target (the truth stream's target_box, converted from
frame pixels to CSS pixels through the canvas's bounding rect), see `tracking`, engage, watch the drone
follow the moving target in the truth stream, press STOP and see HOLD. Then the simulator is killed (video,
MAVLink and truth die at once): the page must say so, and when tar-sim comes back on the same ports the
page shows the link and the video again without a reload and without restarting the GCS.

The two tests share one simulator, one GCS and one page, and run in file order. Screenshots:
artifacts/web/e2e-*.png; the /api/status timeline: artifacts/web/e2e-timeline.jsonl.
"""

from __future__ import annotations

import itertools
import math
import re
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlparse

import httpx
import pytest
from playwright.sync_api import expect

from tests.sim_process import GcsProcess, SimProcess
from tests.web.conftest import ARTIFACTS, VIEWPORT, screenshot
from tests.web.e2e_helpers import CANVAS_RECT_JS, Sample, StatusSampler, frame_to_css

pytestmark = [pytest.mark.slow, pytest.mark.browser, pytest.mark.models]

TOKEN = "e2e-browser-token"
TAKEOFF_M = 6.0
FOLLOW_S = 10.0
# apriltag_sine's path, shortened from 12 m to 5 m north-south: the tag (0.4 m/s, +-1.5 m sideways) stays in
# the hovering drone's view (+-3.1 m x +-4.2 m on the ground at 6 m) while the models acquire it, however
# slow a loaded CI machine makes that; once engaged, only following keeps the drone over it.
SHORT_PATH = {"target": {"motion": {"length_m": 5.0}}}
# The viser iframe renders WebGL on the CPU (SwiftShader); tests/web/test_page.py covers it. Here it gets a
# blank page so that the CPU goes to the vision pipeline under test.
BLANK = "<!doctype html><title>3D view off in this test</title>"


@pytest.fixture(scope="module")
def sim() -> Iterator[SimProcess]:
    """tar-sim, scenario apriltag_sine on a 5 m path, on free ports."""
    with SimProcess("apriltag_sine", overrides=SHORT_PATH) as s:
        yield s


@pytest.fixture(scope="module")
def gcs(sim: SimProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[GcsProcess]:
    folder = tmp_path_factory.mktemp("gcs-e2e")
    with GcsProcess(sim.gcs_config(folder, flight={"takeoff_alt_m": TAKEOFF_M}), TOKEN) as g:
        yield g
        print("tar-gcs serve output (tail):\n" + "\n".join(g.output[-30:]))


@pytest.fixture(scope="module")
def sampler(gcs: GcsProcess) -> Iterator[StatusSampler]:
    s = StatusSampler(gcs.url).start()
    yield s
    s.stop()
    s.save(ARTIFACTS / "e2e-timeline.jsonl")


@pytest.fixture(scope="module")
def page(browser: Any, gcs: GcsProcess, sampler: StatusSampler) -> Iterator[Any]:
    """The operator page opened with ?token=; JS errors land in page.e2e_errors."""
    ctx = browser.new_context(viewport=VIEWPORT)
    viser = sampler.wait(lambda r: True, 10, "a status answer") and (sampler.latest or {}).get("viser_url")
    if viser:
        port = urlparse(viser).port
        ctx.route(re.compile(rf"^http://[^/]+:{port}/"), lambda route: route.fulfill(body=BLANK))
    p = ctx.new_page()
    errors: list[str] = []
    p.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    p.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    p.e2e_errors = errors
    p.goto(f"{gcs.url}/?token={TOKEN}")
    yield p
    ctx.close()


def status(url: str) -> dict[str, Any]:
    return httpx.get(url + "/api/status", timeout=5.0).json()


def confirm(page: Any, action: str) -> None:
    """Click a dangerous action's button, then the confirm element."""
    page.get_by_test_id(action).click()
    expect(page.get_by_test_id("confirm")).to_be_visible()
    page.get_by_test_id("confirm").click()
    expect(page.get_by_test_id("confirm")).to_be_hidden()


def draw_box(page: Any, box: list[float]) -> None:
    """Drag a box on the live video from frame pixel (x0, y0) to (x1, y1), as an operator does."""
    rect = page.evaluate(CANVAS_RECT_JS)
    assert (rect["fw"], rect["fh"]) == (640, 480)
    page.mouse.move(*frame_to_css(rect, box[0], box[1]))
    page.mouse.down()
    page.mouse.move(*frame_to_css(rect, (box[0] + box[2]) / 2, (box[1] + box[3]) / 2), steps=5)
    page.mouse.move(*frame_to_css(rect, box[2], box[3]), steps=5)
    page.mouse.up()


def take_off(page: Any, sampler: StatusSampler) -> None:
    link = page.get_by_test_id("link-state")
    expect(link).to_contain_text("connected", timeout=30_000)
    page.wait_for_function("window.tarStats.frames >= 10", timeout=30_000)
    expect(page.get_by_test_id("video-stale")).to_be_hidden()
    screenshot(page, "e2e-connected")
    sampler.wait(lambda r: (sampler.latest or {})["vehicle"]["health_ok"], 20, "vehicle health ok")
    confirm(page, "arm")
    expect(page.get_by_test_id("armed-state")).to_have_text("ARMED", timeout=10_000)
    confirm(page, "takeoff")
    sampler.wait(lambda r: abs((r.alt_m or 0.0) - TAKEOFF_M) < 0.15, 30, f"the drone at {TAKEOFF_M} m")


def select_target(page: Any, sampler: StatusSampler) -> Sample:
    """Box the target where the truth stream says it is; returns the first `tracking` sample."""
    models = lambda r: (sampler.latest or {})["track"]["models_ready"]  # noqa: E731
    sampler.wait(models, 90, "the models loaded")
    sampler.wait(lambda r: r.visible and r.truth_box, 10, "the target in view")
    box = status(sampler.url)["truth"]["target_box"]  # the freshest: the tag moves ~30 px/s in the image
    assert box is not None, "the target left the view"
    t_box = sampler.now()
    draw_box(page, box)
    expect(page.get_by_test_id("message")).to_contain_text("box query")
    expect(page.get_by_test_id("track-state")).to_contain_text("tracking", timeout=60_000)
    hit = sampler.wait(lambda r: r.track == "tracking", 5, "tracking in /api/status")
    screenshot(page, "e2e-tracking")
    print(f"box drawn -> tracking: {hit.t - t_box:.1f} s, IoU with the truth box {hit.iou}")
    assert hit.iou is not None, sampler.tail()
    if hit.iou <= 0.3:
        time.sleep(15.0)  # for the report: does verification notice, and does it find the target again?
        rows = sampler.since(hit.t - 1)
        changes = [r.brief() for p, r in itertools.pairwise(rows) if r.track != p.track]
        pytest.fail(
            f"`tracking` began {hit.t - t_box:.1f} s after the box query with the track box {hit.box} off "
            f"the truth box {hit.truth_box} (IoU {hit.iou:.2f}); state changes in the next 15 s: {changes}\n"
            f"{sampler.tail()}"
        )
    return hit


def follow(page: Any, sampler: StatusSampler) -> list[Sample]:
    """Engage and watch FOLLOW_S seconds of the truth stream; returns the samples of that window."""
    confirm(page, "engage")
    expect(page.get_by_test_id("offboard-state")).to_contain_text("engaged", timeout=10_000)
    expect(page.get_by_test_id("flight-mode")).to_contain_text("OFFBOARD", timeout=5_000)
    t0 = sampler.now()
    time.sleep(FOLLOW_S / 2)
    screenshot(page, "e2e-following")
    time.sleep(FOLLOW_S / 2)
    return [r for r in sampler.since(t0) if r.dist_m is not None]


def path_m(points: list[list[float]]) -> float:
    """Length of a polyline of (north, east) points, metres."""
    return sum(math.dist(p, q) for p, q in itertools.pairwise(points))


def check_follow(rows: list[Sample], timeline: str) -> None:
    """The drone went where the target went and stayed over it, engaged throughout."""
    assert len(rows) > 20, f"too few samples while following:\n{timeline}"
    target_m = path_m([r.target_ne for r in rows if r.target_ne])
    drone_m = path_m([r.drone_ne for r in rows if r.drone_ne])
    dists = [r.dist_m or 0.0 for r in rows]
    late = dists[len(dists) // 2 :]
    summary = (
        f"target went {target_m:.2f} m, drone {drone_m:.2f} m; drone-target distance {dists[0]:.2f} -> "
        f"{dists[-1]:.2f} m (max {max(dists):.2f}, 2nd half mean {sum(late) / len(late):.2f});\n{timeline}"
    )
    assert target_m > 2.5, f"the target barely moved: nothing to follow: {summary}"
    assert all(r.engaged for r in rows), f"the follow stopped: {summary}"
    assert drone_m > 0.6 * target_m, f"the drone did not follow: {summary}"
    assert max(dists) < 2.0, f"the target got away: {summary}"
    assert sum(late) / len(late) < 1.0, f"the drone lags the target: {summary}"
    tracked = sum(r.track == "tracking" for r in rows) / len(rows)
    assert tracked > 0.8, f"tracking {tracked:.0%} of the follow: {summary}"
    print(f"follow: {summary.split(';')[0]}")


def test_box_on_live_video_tracks_follows_and_stops(page: Any, sampler: StatusSampler) -> None:
    take_off(page, sampler)
    select_target(page, sampler)
    rows = follow(page, sampler)
    check_follow(rows, "\n".join(r.brief() for r in rows[::5]))
    t_stop = time.monotonic()
    page.get_by_test_id("stop").click()
    expect(page.get_by_test_id("flight-mode")).to_contain_text("HOLD", timeout=2_500)
    stop_to_hold_s = time.monotonic() - t_stop
    screenshot(page, "e2e-hold")
    expect(page.get_by_test_id("offboard-state")).to_contain_text("off")
    print(f"STOP click -> HOLD chip: {stop_to_hold_s:.2f} s")
    assert page.e2e_errors == [], page.e2e_errors


def test_sim_killed_then_restarted_comes_back_without_reload(page: Any, sim: SimProcess) -> None:
    link, stale = page.get_by_test_id("link-state"), page.get_by_test_id("video-stale")
    expect(link).to_contain_text("connected", timeout=10_000)
    page.evaluate("window.e2eSamePage = true")
    sim.kill()
    expect(stale).to_be_visible(timeout=5_000)
    expect(link).to_contain_text("LOST", timeout=5_000)
    expect(page.get_by_test_id("track-state")).to_contain_text("no video")
    screenshot(page, "e2e-sim-killed")
    frames = page.evaluate("window.tarStats.frames")
    sim.start()
    expect(link).to_contain_text("connected", timeout=30_000)
    expect(stale).to_be_hidden(timeout=30_000)
    page.wait_for_function(f"window.tarStats.frames > {frames + 30}", timeout=20_000)
    assert page.evaluate("window.e2eSamePage === true"), "the page was reloaded"
    screenshot(page, "e2e-sim-back")
    assert page.e2e_errors == [], page.e2e_errors
