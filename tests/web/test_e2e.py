"""End to end through the real parts: `tar-sim` + `tar-gcs serve` as processes, the page in Debian's Chromium.

The operator's whole job, by mouse on the live page, 3D view included: wait for the link and the video,
run the viser 3D view (the page starts it paused where WebGL is software, as in headless Chromium), arm and
take off through the confirm element, draw a box around the target (the truth stream's target_box,
converted from frame pixels to CSS pixels through the canvas's bounding rect), see `tracking`, engage,
watch the drone follow the moving target in the truth stream, press STOP and see HOLD. Then the simulator
is killed (video, MAVLink and truth die at once): the page must say so, and when tar-sim comes back on the
same ports the page shows the link and the video again without a reload and without restarting the GCS.

The scenario is `make run`'s: apriltag_sine with its 12 m path. The module runs twice: `alone` (page at
1400x900) and `cpu-hog` (one busy-loop process per core beside everything, same priority, from before the
GCS starts; page at 1920x1080). Within a run the two tests share one simulator, one GCS and one page, in
file order. While following, a watchdog event on data the GCS could not have had newer (tar-sim, which
renders, encodes and serves on this machine beside the GCS and the browser, sent nothing newer in time, or
the GCS's frame reader slept on its socket meanwhile) is the camera's and is reported; one on data the GCS
had newer frames for fails the test. Screenshots: artifacts/web/e2e-<run>-<step>.png; the /api/status
timeline: artifacts/web/e2e-<run>-timeline.jsonl; the GCS's output: artifacts/web/e2e-<run>-gcs.log.
"""

from __future__ import annotations

import itertools
import math
import os
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import expect

from tests.sim_process import GcsProcess, SimProcess
from tests.web.conftest import ARTIFACTS
from tests.web.conftest import screenshot as save_png
from tests.web.e2e_helpers import (
    CpuHog,
    Sample,
    StatusSampler,
    TruthLog,
    draw_box,
    iou,
    run_3d_view,
    wait_shown,
    watchdog_age,
    watchdog_causes,
)
from tests.web.sched_watch import SchedWatch

READER = "gcs:rtsp-source"  # the GCS's frame reader and its decoder's threads (SchedWatch's label)

pytestmark = [pytest.mark.slow, pytest.mark.browser, pytest.mark.models]

TOKEN = "e2e-browser-token"
TAKEOFF_M = 6.0
FOLLOW_S = 25.0  # the follow: long enough to go from one end of the 12 m path to the other
HOG_LAG = (
    "issue 12: beside one busy loop per core the follow holds (tracked 100 %, tag in view 100 %, no "
    "watchdog zero from the GCS), but the P servo (the paper's) lags the 0.6 m/s tag by a 2nd-half mean "
    "near the test's 1.0 m: 0.95-1.08 m on 2026-12-17 (tar-sim at 17-20 fps), 0.82-0.90 m in 11 runs on "
    "12-24 (30 fps); the test failed in that day's official CI run, on a busier machine (docs/benchmarks.md)"
)
CLOSE_IN_S = 5.0  # the drone's time to close in on where the tag was at engage (up to ~2.5 m at ~1 m/s)
VIEWPORTS = {"alone": {"width": 1400, "height": 900}, "cpu-hog": {"width": 1920, "height": 1080}}
# On the 12 m path (0.4 m/s, +-1.5 m sideways) the tag is in the hovering drone's view (+-3.1 m x +-4.2 m
# on the ground at 6 m) about 21 s of each 30 s pass: waiting for it takes at most one pass.
IN_VIEW_WAIT_S = 35.0
# the box the harness drew must be the held frame's target (its two corners from one picture); else redrawn
DRAWN_IOU, MAX_DRAWS = 0.7, 3
RUN: dict[str, str] = {}  # the module's current run ("alone" / "cpu-hog"), for the screenshots' names


def screenshot(page: Any, step: str) -> None:
    save_png(page, f"e2e-{RUN['load']}-{step}")


@pytest.fixture(scope="module", params=list(VIEWPORTS))
def load(request: pytest.FixtureRequest) -> Iterator[str]:
    """The machine as the run finds it, or with one busy-loop process per core beside everything."""
    RUN["load"] = request.param
    if request.param == "alone":
        yield request.param
        return
    with CpuHog():
        yield request.param


@pytest.fixture(scope="module")
def sim(load: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimProcess]:
    """tar-sim, scenario apriltag_sine as `make run` starts it (its 12 m path), on free ports; its truth
    records also in a JSONL file (the truth of the frame the page shows, for drawing on it), and when each
    frame left its encoder in another (to tell a late camera from a late GCS)."""
    d = tmp_path_factory.mktemp("sim-truth")
    with SimProcess("apriltag_sine", truth_file=d / "truth.jsonl", frames_log=d / "sent.jsonl") as s:
        yield s


@pytest.fixture(scope="module")
def gcs(sim: SimProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[GcsProcess]:
    folder = tmp_path_factory.mktemp("gcs-e2e")
    with GcsProcess(sim.gcs_config(folder, flight={"takeoff_alt_m": TAKEOFF_M}), TOKEN) as g:
        yield g
        print("tar-gcs serve output (tail):\n" + "\n".join(g.output[-30:]))
        (ARTIFACTS / f"e2e-{RUN['load']}-gcs.log").write_text("\n".join(g.output) + "\n")


@pytest.fixture(scope="module")
def sampler(gcs: GcsProcess, load: str) -> Iterator[StatusSampler]:
    s = StatusSampler(gcs.url).start()
    yield s
    s.stop()
    s.save(ARTIFACTS / f"e2e-{load}-timeline.jsonl")


@pytest.fixture(scope="module")
def page(browser: Any, gcs: GcsProcess, sampler: StatusSampler, load: str) -> Iterator[Any]:
    """The operator page opened with #token=, its 3D view running; JS errors land in page.e2e_errors."""
    ctx = browser.new_context(viewport=VIEWPORTS[load])
    p = ctx.new_page()
    errors: list[str] = []
    p.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    p.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    p.e2e_errors = errors
    p.goto(f"{gcs.url}/#token={TOKEN}")
    run_3d_view(p)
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


def take_off(page: Any, sampler: StatusSampler) -> None:
    link = page.get_by_test_id("link-state")
    expect(link).to_contain_text("connected", timeout=30_000)
    page.wait_for_function("window.tarStats.frames >= 10", timeout=30_000)
    expect(page.get_by_test_id("video-stale")).to_be_hidden()
    screenshot(page, "connected")
    sampler.wait(lambda r: (sampler.latest or {})["vehicle"]["health_ok"], 20, "vehicle health ok")
    confirm(page, "arm")
    expect(page.get_by_test_id("armed-state")).to_have_text("ARMED", timeout=10_000)
    confirm(page, "takeoff")
    sampler.wait(lambda r: abs((r.alt_m or 0.0) - TAKEOFF_M) < 0.15, 30, f"the drone at {TAKEOFF_M} m")
    screenshot(page, "airborne")


def select_target(page: Any, sampler: StatusSampler, truth_file: Path) -> Sample:
    """Box the target where the truth stream says it is; returns the first `tracking` sample."""
    models = lambda r: (sampler.latest or {})["track"]["models_ready"]  # noqa: E731
    sampler.wait(models, 90, "the models loaded")
    # well inside the view, as the operator drew it: >= 60 px from every edge
    inside = lambda b: b and b[0] > 60 and b[1] > 60 and b[2] < 580 and b[3] < 420  # noqa: E731
    sampler.wait(lambda r: r.visible and inside(r.truth_box), IN_VIEW_WAIT_S, "the target well in view")
    truth = TruthLog(truth_file)
    shown = wait_shown(page, truth, inside, IN_VIEW_WAIT_S, "the target well in view")  # the page lags
    for attempt in range(1, MAX_DRAWS + 1):
        t_box = sampler.now()
        drawn, truth_box, drag_s = draw_box(page, truth, shown)
        expect(page.get_by_test_id("message")).to_contain_text("box query")
        drawn_iou = iou(drawn, truth_box) or 0.0
        if drawn_iou >= DRAWN_IOU or attempt == MAX_DRAWS:
            break
        # the page painted a newer frame between the harness's reading of the first corner and its press
        # (the tag moves ~6 px a frame): the box drawn is not the tag's, so clear it and draw again, as an
        # operator whose box slipped would
        print(f"[{RUN['load']}] box drawn {[round(v) for v in drawn]} on the truth {truth_box}: IoU "
              f"{drawn_iou:.2f}, drawn again")  # fmt: skip
        page.get_by_test_id("clear-target").click()
        expect(page.get_by_test_id("message")).to_contain_text("target cleared")
        shown = wait_shown(page, truth, inside, IN_VIEW_WAIT_S, "the target well in view")
    assert drawn_iou >= DRAWN_IOU, f"the harness drew {drawn} on the truth {truth_box} {MAX_DRAWS} times"
    screenshot(page, "box-drawn")
    expect(page.get_by_test_id("track-state")).to_contain_text("TRACKING", timeout=60_000)
    t_chip = sampler.now()
    first = next((r for r in sampler.since(t_box) if r.track == "tracking"), None)
    hit = first or sampler.wait(lambda r: r.track == "tracking", 5, "tracking in /api/status")
    screenshot(page, "tracking")
    print(
        f"[{RUN['load']}] box drawn -> tracking: {hit.t - t_box:.2f} s in /api/status, "
        f"{t_chip - t_box:.2f} s on the page's chip (the drag took {drag_s:.2f} s; box drawn "
        f"{[round(v) for v in drawn]}, the held frame's truth {[round(v) for v in truth_box]}); IoU with the "
        f"truth box {hit.iou}"
    )
    searched = [r.brief() for r in sampler.since(t_box) if r.t <= hit.t and r.phase == "acquire_search"]
    assert searched == [], f"the operator's box turned into a search: {searched}"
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
    screenshot(page, "following")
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
    # where the tag was when the operator engaged is not the follow's: from CLOSE_IN_S on it must stay close
    settled = [r.dist_m or 0.0 for r in rows if r.t >= rows[0].t + CLOSE_IN_S]
    assert max(settled) < 2.0, f"the target got away: {summary}"
    assert sum(late) / len(late) < 1.0, f"the drone lags the target: {summary}"
    tracked = sum(r.track == "tracking" for r in rows) / len(rows)
    in_view = sum(bool(r.visible) for r in rows) / len(rows)
    fps = statistics.median(r.stream_fps for r in rows)
    print(
        f"[{RUN['load']}] follow {FOLLOW_S:.0f} s: {';'.join(summary.split(';')[:2])}; "
        f"tracking {tracked:.0%}, "
        f"tag in view {in_view:.0%}, stream {fps:.0f} fps (median)"
    )
    assert tracked > 0.8, f"tracking {tracked:.0%} of the follow: {summary}"


@pytest.mark.timeout(600)  # models loading beside a CPU hog, takeoff, up to a pass of the tag, the follow
def test_box_on_live_video_tracks_follows_and_stops(
    page: Any, sampler: StatusSampler, sim: SimProcess, gcs: GcsProcess, request: pytest.FixtureRequest
) -> None:
    if RUN["load"] == "cpu-hog":
        request.applymarker(pytest.mark.xfail(reason=HOG_LAG, strict=False))
    take_off(page, sampler)
    select_target(page, sampler, sim.truth_file)
    t_follow = sampler.now()
    # the GCS's threads, sampled: did a newer frame reach its reader before a watchdog event? With
    # TAR_E2E_SCHED=1 tar-sim's too, and which threads ran or queued for a core around each watchdog event
    # (artifacts/web/e2e-<run>-sched.md)
    pids = {"gcs": gcs.proc.pid}  # type: ignore[union-attr]
    if os.environ.get("TAR_E2E_SCHED"):
        pids["sim"] = sim.proc.pid  # type: ignore[union-attr]
    watch = SchedWatch(pids, 0.025).start()
    wall0 = time.time()
    rows = follow(page, sampler)
    wall1 = time.time()
    events = sampler.timed_events_since(t_follow, "watchdog")
    sent = TruthLog(sim.frames_log, "sent")  # type: ignore[arg-type]
    reader_ms, _ = watch.between(wall0, wall1).get(READER, (0.0, 0.0))
    frame_ms = reader_ms / max(1, sent.count_between(wall0, wall1))  # the reader's mean CPU per frame
    camera, watchdog = watchdog_causes(
        events, sent, lambda t0, t1: watch.frame_reader_idle(t0, t1, READER, frame_ms)
    )
    watch.stop()
    # the GCS can keep at most the camera's rate: tar-sim renders beside the GCS and the page on this machine
    rendered = TruthLog(sim.truth_file).count_between(wall0, wall1) / (wall1 - wall0)  # type: ignore[arg-type]
    print(
        f"[{RUN['load']}] tar-sim rendered {rendered:.1f} fps and sent "
        f"{sent.count_between(wall0, wall1) / (wall1 - wall0):.1f} fps while following"
    )
    if "sim" in pids:
        cause = {msg: "camera: " if msg in camera else "GCS: " for _, msg in events}
        ages = {msg: watchdog_age(msg) for _, msg in events}  # a message naming no age: its last 0.5 s
        windows = [(at - (ages[msg] or 0.5), at, cause[msg] + msg) for at, msg in events]
        (ARTIFACTS / f"e2e-{RUN['load']}-sched.md").write_text(watch.table(windows, top=8) + "\n")
    check_follow(rows, "\n".join(r.brief() for r in rows[::5]))
    print(
        f"[{RUN['load']}] watchdog while following: {len(watchdog)} the GCS's, {len(camera)} the camera's "
        f"(tar-sim sent nothing newer in time, or nothing newer reached the GCS's frame reader; it took "
        f"{frame_ms:.1f} ms CPU per frame): {camera}"
    )
    assert watchdog == [], f"the offboard watchdog acted on the GCS's late target data: {watchdog}"
    t_stop = time.monotonic()
    page.get_by_test_id("stop").click()
    expect(page.get_by_test_id("flight-mode")).to_contain_text("HOLD", timeout=2_500)
    stop_to_hold_s = time.monotonic() - t_stop
    screenshot(page, "hold")
    expect(page.get_by_test_id("offboard-state")).to_contain_text("off")
    print(f"STOP click -> HOLD chip: {stop_to_hold_s:.2f} s")
    assert page.e2e_errors == [], page.e2e_errors


def wait_painted(page: Any, url: str, after: int, more: int, timeout_s: float) -> None:
    """Wait until the page painted `more` frames after its count `after`; else fail saying where the video
    stopped: in the GCS (its last processed frame does not advance) or in the page (it does)."""
    try:
        page.wait_for_function(f"window.tarStats.frames > {after + more}", timeout=timeout_s * 1e3)
        return
    except PlaywrightError:
        pass
    s0 = status(url)
    time.sleep(1.0)
    s1 = status(url)
    shown = page.evaluate("[window.tarStats.frames, (window.tarStats.lastHeader || {}).frame]")
    raise AssertionError(
        f"the page painted {shown[0] - after} frames in {timeout_s:.0f} s (wanted > {more}; its newest is "
        f"frame {shown[1]}); the GCS's last processed frame went {s0['track']['frame']} -> "
        f"{s1['track']['frame']} in 1 s, its stream: {s1['stream']}"
    )


def test_sim_killed_then_restarted_comes_back_without_reload(
    page: Any, sim: SimProcess, gcs: GcsProcess
) -> None:
    link, stale = page.get_by_test_id("link-state"), page.get_by_test_id("video-stale")
    errors_before = len(page.e2e_errors)  # the page is the module's: what the test before it left is its own
    expect(link).to_contain_text("connected", timeout=10_000)
    page.evaluate("window.e2eSamePage = true")
    sim.kill()
    expect(stale).to_be_visible(timeout=5_000)
    expect(link).to_contain_text("LOST", timeout=5_000)
    expect(page.get_by_test_id("track-state")).to_contain_text("no video")
    screenshot(page, "sim-killed")
    frames = page.evaluate("window.tarStats.frames")
    sim.start()
    expect(link).to_contain_text("connected", timeout=30_000)
    expect(stale).to_be_hidden(timeout=30_000)
    wait_painted(page, gcs.url, frames, 30, 20.0)
    assert page.evaluate("window.e2eSamePage === true"), "the page was reloaded"
    screenshot(page, "sim-back")
    assert page.e2e_errors[errors_before:] == [], page.e2e_errors[errors_before:]
