"""The operator's page in Debian's Chromium against the served app with a ScriptedMission (real JPEG video).

Screenshots land in artifacts/web/. Every test fails on an uncaught JS error or a console error
(the `open_page` fixture), except the ones a test expects and names.
"""

from __future__ import annotations

import base64
import itertools
import re
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pytest
from playwright.sync_api import expect

from server.pipeline.types import Box, Click, Template, Text
from tests.web.conftest import Gcs, PageErrors, screenshot, serve_scripted

pytestmark = [pytest.mark.browser, pytest.mark.slow]

DANGEROUS = ["arm", "takeoff", "engage", "land", "rtl"]
CANVAS_JS = """() => {
  const c = document.querySelector('[data-testid="video"]');
  const r = c.getBoundingClientRect();
  return {fw: +c.dataset.frameWidth, fh: +c.dataset.frameHeight, cw: c.width, ch: c.height,
          x: r.left, y: r.top, w: r.width, h: r.height, index: +c.dataset.frameIndex,
          png: c.toDataURL("image/png")};
}"""


def wait_until(pred: Callable[[], Any], timeout_s: float = 5.0, what: str = "condition") -> Any:
    """Poll pred() until truthy; fail with `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def canvas(page: Any) -> dict[str, Any]:
    """The video canvas: frame size attributes, CSS box, index of the frame shown and its pixels (RGB)."""
    info = page.evaluate(CANVAS_JS)
    png = base64.b64decode(info.pop("png").split(",", 1)[1])
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    info["rgb"] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return info


def decoded(gcs: Gcs, index: int) -> np.ndarray:
    """The frame the mission sent as `index`, decoded: HxWx3 uint8 RGB."""
    jpeg = gcs.mission.jpegs[index % gcs.mission.loop_frames]
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@pytest.fixture
def page(gcs: Gcs, open_page: Callable[..., Any]) -> Any:
    """The operator page on a freshly reset scripted mission, with video playing."""
    gcs.mission.reset()
    p = open_page(gcs)
    p.wait_for_function("window.tarStats.frames >= 3", timeout=20_000)
    return p


def test_video_shows_the_frames_and_fills_the_element(gcs: Gcs, page: Any) -> None:
    c = canvas(page)
    assert (c["fw"], c["fh"]) == (640, 480)
    assert (c["cw"], c["ch"]) == (640, 480)
    assert abs(c["w"] / c["h"] - 640 / 480) < 0.005, "picture must fill the element: same aspect as the frame"
    assert abs(c["w"] - 640) > 50, "this window size must scale the canvas"
    assert c["rgb"].std() > 20, "canvas looks blank"
    # What is painted is the frame the mission sent (track idle: no overlay on the canvas).
    diff = np.abs(c["rgb"].astype(np.int16) - decoded(gcs, c["index"]).astype(np.int16))
    assert diff.mean() < 4.0
    screenshot(page, "video-idle")


@pytest.mark.parametrize("viewport", [{"width": 1400, "height": 860}, {"width": 820, "height": 900}])
def test_click_becomes_a_click_query_at_the_frame_pixel(
    gcs: Gcs, open_page: Callable[..., Any], viewport: dict[str, int]
) -> None:
    gcs.mission.reset()
    page = open_page(gcs, viewport=viewport)
    page.wait_for_function("window.tarStats.frames >= 1", timeout=20_000)
    c = canvas(page)
    assert abs(c["w"] - 640) > 50, "the canvas must be scaled at this window size"
    for u, v in [(0.3, 0.55), (0.9, 0.1)]:
        n = len(gcs.mission.queries)
        page.mouse.click(c["x"] + u * c["w"], c["y"] + v * c["h"])
        wait_until(lambda n=n: len(gcs.mission.queries) > n, what="a click query")
        q = gcs.mission.queries[-1]
        assert isinstance(q, Click)
        assert abs(q.x - u * 640) <= 2, (q, u * 640)
        assert abs(q.y - v * 480) <= 2, (q, v * 480)


def test_drag_becomes_a_box_query(gcs: Gcs, page: Any) -> None:
    c = canvas(page)
    to_css = lambda x, y: (c["x"] + x * c["w"] / 640, c["y"] + y * c["h"] / 480)  # noqa: E731
    page.mouse.move(*to_css(400, 300))
    page.mouse.down()
    page.mouse.move(*to_css(300, 250), steps=6)
    page.mouse.move(*to_css(200, 150), steps=6)
    page.mouse.up()
    q = wait_until(lambda: gcs.mission.queries and gcs.mission.queries[-1], what="a box query")
    assert isinstance(q, Box)
    assert np.allclose([q.x0, q.y0, q.x1, q.y1], [200, 150, 400, 300], atol=2), q


def test_template_upload_reaches_the_mission(gcs: Gcs, page: Any) -> None:
    assert gcs.mission.first_frame is not None
    crop = np.ascontiguousarray(gcs.mission.first_frame[100:180, 200:300])
    ok, png = cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    assert ok
    page.set_input_files(
        '[data-testid="template-input"]',
        files=[{"name": "cat.png", "mimeType": "image/png", "buffer": png.tobytes()}],
    )
    q = wait_until(lambda: gcs.mission.queries and gcs.mission.queries[-1], what="a template query")
    assert isinstance(q, Template)
    assert np.array_equal(q.image, crop)
    expect(page.get_by_test_id("message")).to_contain_text("template")


def test_a_text_query_reaches_the_mission(gcs: Gcs, page: Any) -> None:
    field, msg = page.get_by_test_id("text-query"), page.get_by_test_id("message")
    field.fill("  the orange cat ")
    page.get_by_test_id("text-find").click()
    wait_until(lambda: gcs.mission.queries, what="a text query")
    assert gcs.mission.queries == [Text("the orange cat")]
    expect(msg).to_have_text("text query: the orange cat")
    expect(msg).to_have_class("msg")
    # Enter submits too, and a space typed in the field is a space, not STOP.
    field.fill("")
    field.press_sequentially("a red car")
    field.press("Enter")
    wait_until(lambda: len(gcs.mission.queries) == 2, what="a second text query")
    assert gcs.mission.queries[-1] == Text("a red car")
    expect(msg).to_have_text("text query: a red car")
    assert gcs.mission.actions == []
    # Once sent, the field lets go of the focus: Space is STOP again.
    page.keyboard.press("Space")
    wait_until(lambda: gcs.mission.actions == ["hold"], what="hold from Space after a text query")


def test_a_refused_text_query_shows_the_refusal(gcs: Gcs, page: Any, page_errors: PageErrors) -> None:
    page_errors.allow(r"status of 501")
    refusal = "text queries need a CLIP checkpoint: set models.clip_dir to its folder"
    gcs.mission.text_unsupported = refusal
    page.get_by_test_id("text-query").fill("the red car")
    page.get_by_test_id("text-query").press("Enter")
    msg = page.get_by_test_id("message")
    expect(msg).to_have_text(refusal)
    expect(msg).to_have_class("msg bad")
    expect(msg).to_have_attribute("title", refusal)  # the whole line on hover when the row cuts it
    assert gcs.mission.queries == []
    screenshot(page, "text-refused")


CONTROLS_JS = """() => Object.fromEntries(
  ["template-input", "text-query", "text-find", "clear-target", "message", "stop", "video"].map((id) => {
    const r = document.querySelector(`[data-testid="${id}"]`).getBoundingClientRect();
    return [id, {top: r.top, bottom: r.bottom, left: r.left, right: r.right, w: r.width, h: r.height}]; }))"""


@pytest.mark.parametrize("viewport", [{"width": 1400, "height": 900}, {"width": 1920, "height": 1080}])
def test_the_text_field_sits_in_the_controls_row(
    gcs: Gcs, open_page: Callable[..., Any], viewport: dict[str, int], page_errors: PageErrors
) -> None:
    """One line of controls, the message on its own line under them: a long refusal moves nothing."""
    page_errors.allow(r"status of 501")
    gcs.mission.reset()
    page = open_page(gcs, viewport=viewport)
    page.wait_for_function("window.tarStats.frames >= 1", timeout=20_000)
    before = page.evaluate(CONTROLS_JS)
    line = [before[k] for k in ("template-input", "text-query", "text-find", "clear-target")]
    mid = [(b["top"] + b["bottom"]) / 2 for b in line]
    assert max(mid) - min(mid) < 8, f"the controls must stay on one line: {before}"
    assert all(a["right"] <= b["left"] for a, b in itertools.pairwise(line)), before
    assert before["text-query"]["w"] >= 200, before
    msg = before["message"]
    assert msg["top"] >= max(b["bottom"] for b in line), before
    assert msg["w"] >= before["video"]["w"] - 2, before
    assert msg["h"] > 10, before
    gcs.mission.text_unsupported = "text queries need a CLIP checkpoint: set models.clip_dir " + "x" * 300
    page.get_by_test_id("text-query").fill("the red car")
    page.get_by_test_id("text-find").click()
    expect(page.get_by_test_id("message")).to_contain_text("models.clip_dir")
    after = page.evaluate(CONTROLS_JS)
    assert after["stop"] == before["stop"], (before, after)
    assert after["video"] == before["video"], (before, after)
    for testid in ("text-query", "text-find", "message", "video", "stop"):
        expect(page.get_by_test_id(testid)).to_be_in_viewport()
    screenshot(page, f"controls-{viewport['width']}x{viewport['height']}")


@pytest.mark.parametrize("action", DANGEROUS)
def test_dangerous_actions_ask_first(gcs: Gcs, page: Any, action: str) -> None:
    confirm = page.get_by_test_id("confirm")
    page.get_by_test_id(action).click()
    expect(confirm).to_be_visible()
    if action == "arm":
        screenshot(page, "confirm-arm")
    page.get_by_test_id("cancel").click()
    expect(confirm).to_be_hidden()
    page.get_by_test_id(action).click()
    page.keyboard.press("Escape")
    expect(confirm).to_be_hidden()
    time.sleep(0.3)
    assert gcs.mission.actions == [], "cancel / Esc must send nothing"
    page.get_by_test_id(action).click()
    confirm.click()
    wait_until(lambda: gcs.mission.actions == [action], what=f"{action} after confirm")
    expect(page.get_by_test_id("message")).to_contain_text(action)


def test_stop_acts_at_once_and_space_is_stop(gcs: Gcs, page: Any) -> None:
    page.get_by_test_id("stop").click()
    wait_until(lambda: gcs.mission.actions == ["hold"], what="hold")
    expect(page.get_by_test_id("confirm")).to_be_hidden()
    # Space on a focused danger button is STOP, never that button.
    page.get_by_test_id("arm").focus()
    page.keyboard.press("Space")
    wait_until(lambda: gcs.mission.actions == ["hold", "hold"], what="hold from Space")
    time.sleep(0.2)
    expect(page.get_by_test_id("confirm")).to_be_hidden()
    # Space while a confirmation is open: STOP, and the pending action is dropped.
    page.get_by_test_id("takeoff").click()
    expect(page.get_by_test_id("confirm")).to_be_visible()
    page.keyboard.press("Space")
    expect(page.get_by_test_id("confirm")).to_be_hidden()
    wait_until(lambda: gcs.mission.actions == ["hold"] * 3, what="hold from Space in the dialog")
    expect(page.get_by_test_id("flight-mode")).to_contain_text("HOLD")


def test_link_state_follows_the_vehicle_link(gcs: Gcs, page: Any) -> None:
    link = page.get_by_test_id("link-state")
    expect(link).to_contain_text("connected")
    gcs.mission.set_link(False)
    expect(link).not_to_contain_text("connected")
    expect(link).to_contain_text("LOST")
    screenshot(page, "link-lost")
    gcs.mission.set_link(True)
    expect(link).to_contain_text("connected")


def test_stream_loss_is_shown_and_video_resumes(gcs: Gcs, page: Any) -> None:
    stale = page.get_by_test_id("video-stale")
    expect(stale).to_be_hidden()
    gcs.mission.set_stream(False)
    expect(stale).to_be_visible(timeout=5_000)
    expect(page.get_by_test_id("stream-state")).to_contain_text("down")
    screenshot(page, "video-lost")
    frames = page.evaluate("window.tarStats.frames")
    gcs.mission.set_stream(True)
    expect(stale).to_be_hidden(timeout=5_000)
    page.wait_for_function(f"window.tarStats.frames > {frames + 5}", timeout=10_000)


def test_track_state_and_overlay(gcs: Gcs, page: Any) -> None:
    track = page.get_by_test_id("track-state")
    expect(track).to_contain_text("idle")
    c = canvas(page)
    page.mouse.click(c["x"] + c["w"] / 2, c["y"] + c["h"] / 2)
    expect(track).to_have_text("TRACKING 0.82", timeout=5_000)  # the calibrated confidence
    page.wait_for_timeout(300)
    c = canvas(page)
    box = gcs.mission.boxes[c["index"] % gcs.mission.loop_frames]
    assert box is not None
    # The mask outline (blue, an ellipse in the box) is painted over the frame at 45 degrees.
    cx, cy = box.center
    px, py = round(cx + 0.7071 * (box.x1 - box.x0) / 2), round(cy + 0.7071 * (box.y1 - box.y0) / 2)
    patch = c["rgb"][py - 2 : py + 3, px - 2 : px + 3].astype(int).reshape(-1, 3)
    assert ((patch[:, 2] > 180) & (patch[:, 2] - patch[:, 0] > 80)).any(), patch
    screenshot(page, "tracking")
    gcs.mission.set_stream(False)
    expect(track).to_contain_text("LOST", timeout=5_000)


def test_settings_change_is_put_and_unsafe_value_refused(
    gcs: Gcs, page: Any, page_errors: PageErrors
) -> None:
    page_errors.allow(r"status of 422")
    page.locator("#settings-panel summary").click()
    field = page.locator("#set-flight-max_horizontal_m_s")
    expect(field).to_have_value("2")
    field.fill("1.5")
    page.get_by_test_id("settings-save").click()
    msg = page.get_by_test_id("settings-msg")
    expect(msg).to_contain_text("applied")
    assert gcs.mission.settings_puts == [{"flight": {"max_horizontal_m_s": 1.5}}]
    assert gcs.mission.settings.flight.max_horizontal_m_s == 1.5
    field.fill("99")
    page.get_by_test_id("settings-save").click()
    expect(msg).to_contain_text("refused")
    expect(msg).to_contain_text("max_horizontal_m_s")
    assert gcs.mission.settings.flight.max_horizontal_m_s == 1.5
    screenshot(page, "settings-refused")


def test_refused_action_shows_a_readable_message(gcs: Gcs, page: Any, page_errors: PageErrors) -> None:
    page_errors.allow(r"status of 409")
    gcs.mission.refuse.add("arm")
    page.get_by_test_id("arm").click()
    page.get_by_test_id("confirm").click()
    msg = page.get_by_test_id("message")
    expect(msg).to_have_text("arm refused: vehicle not armed")
    expect(msg).to_have_class("msg bad")
    assert gcs.mission.actions == []


def test_without_token_the_page_says_how_to_get_one(
    gcs: Gcs, open_page: Callable[..., Any], page_errors: PageErrors
) -> None:
    page_errors.allow(r"status of 401", r"WebSocket")
    gcs.mission.reset()
    page = open_page(gcs, with_token=False)
    msg = page.get_by_test_id("message")
    expect(msg).to_contain_text("token")
    page.get_by_test_id("stop").click()
    expect(msg).to_contain_text("tar-gcs serve")
    assert gcs.mission.actions == []


def test_dashboard_and_runs(gcs: Gcs, page: Any) -> None:
    expect(page.get_by_test_id("dtw")).to_contain_text(" m")
    rows = page.locator('[data-testid="runs"] tbody tr')
    expect(rows).to_have_count(2)
    expect(rows.first).to_contain_text("run-0002")
    expect(rows.first).to_contain_text("0.84")
    page.wait_for_timeout(800)
    lit = page.evaluate(
        """() => { const c = document.getElementById('traj');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0) n++; return n; }"""
    )
    assert lit > 50, "trajectory plot is empty"
    expect(page.get_by_test_id("viser")).to_be_hidden()
    rows.first.get_by_test_id("replay").click()
    expect(page.get_by_test_id("message")).to_contain_text("run-0002 shown in the 3D view")
    assert "replay run-0002" in gcs.mission.actions


def test_viser_iframe_comes_from_status(gcs_with_viser: Gcs, open_page: Callable[..., Any]) -> None:
    page = open_page(gcs_with_viser)
    frame = page.get_by_test_id("viser")
    # Headless Chromium's WebGL is SwiftShader: the page sees it and starts the 3D view paused, unloaded.
    gl = page.wait_for_function("window.tarStats.view3d", timeout=10_000).json_value()
    assert gl["software"] is True, gl
    assert "SwiftShader" in gl["renderer"], gl
    expect(frame).to_be_hidden()
    expect(frame).not_to_have_attribute("src", re.compile("."))
    expect(page.get_by_test_id("viser-placeholder")).to_contain_text("paused: WebGL is software")
    screenshot(page, "viser-paused")
    page.get_by_test_id("viser-run").click()
    expect(frame).to_be_visible()
    # viser itself listens on loopback only; the page loads it through the app, behind the token's cookie
    expect(frame).to_have_attribute("src", re.compile(r"^/view3d/\?"))
    inner = page.frame_locator('[data-testid="viser"]')
    expect(inner.locator("canvas").first).to_be_attached(timeout=20_000)
    viser = next(f for f in page.frames if f.url.startswith(gcs_with_viser.url + "/view3d/"))
    # its own software-WebGL notice is hidden as it appears; the panel's header says it instead
    page.wait_for_function("window.tarStats.view3d.noticesHidden >= 1", timeout=10_000)
    expect(inner.get_by_text("Software WebGL rendering detected")).to_be_hidden()
    expect(page.get_by_test_id("viser-soft")).to_have_text("software WebGL (SwiftShader): costs CPU")
    # viser's desktop layout (its control panel minimised to a bar) needs >= 576 CSS px; the box is narrower
    assert viser.evaluate("window.innerWidth") >= 576
    assert page.evaluate("document.getElementById('viser').getBoundingClientRect().width") < 576
    page.wait_for_timeout(1500)
    screenshot(page, "with-viser")
    # Pause and run again: the same viser page (not reloaded, so its notices do not come back).
    viser.evaluate("window.tarSamePage = true")
    page.get_by_test_id("viser-toggle").click()
    expect(frame).to_be_hidden()
    expect(page.get_by_test_id("viser-run")).to_be_visible()
    page.get_by_test_id("viser-run").click()
    expect(frame).to_be_visible()
    assert viser.evaluate("window.tarSamePage === true"), "the 3D view was reloaded"


def test_the_token_leaves_the_address_bar_and_websockets_carry_it(gcs: Gcs, page: Any) -> None:
    """The page was opened with #token=...; it keeps the token, drops it from the URL, and its
    WebSockets (subprotocol, no ?token=) still get state and video."""
    assert "token" not in page.url
    page.wait_for_function("window.tarStats.frames > 3", timeout=10_000)
    expect(page.get_by_test_id("track-state")).to_contain_text("idle")


def test_a_vehicle_reboot_is_shown(gcs: Gcs, page: Any) -> None:
    gcs.mission.reset()
    message = "vehicle rebooted: its boot time went back from 75.2 s to 0.1 s"
    gcs.mission.events.append({"t": time.time(), "kind": "reboot", "message": message})
    msg = page.get_by_test_id("message")
    expect(msg).to_contain_text(f"VEHICLE: {message}", timeout=2_000)
    expect(msg).to_have_class("msg bad")


def test_video_chip_shows_a_measured_delay_and_track_chip_how_long(
    gcs: Gcs, page: Any, open_page: Callable[..., Any]
) -> None:
    chip = page.get_by_test_id("stream-state")
    expect(chip).to_have_text(re.compile(r"^video: \d+ fps \d+ ms$"), timeout=5_000)
    ms = int(re.search(r"(\d+) ms", chip.inner_text()).group(1))
    # ScriptedMission stamps capture_wall_ms as it sends: WebSocket + JPEG decode + paint, never 0
    assert 1 <= ms < 500, chip.inner_text()
    server, slow = serve_scripted(acquire_s=30.0)  # an acquisition that takes its time
    try:
        p = open_page(slow)
        p.wait_for_function("window.tarStats.frames >= 3", timeout=20_000)
        c = canvas(p)
        p.mouse.click(c["x"] + c["w"] / 2, c["y"] + c["h"] / 2)
        track = p.get_by_test_id("track-state")
        expect(track).to_have_text(re.compile(r"^ACQUIRING \d+\.\d s$"), timeout=5_000)
        expect(track).to_have_text(re.compile(r"^ACQUIRING [2-9]\.\d s$"), timeout=5_000)  # it counts
        screenshot(p, "acquiring")
        p.context.close()  # before its server goes: a refused reconnect would be a console error
    finally:
        server.stop()


@pytest.mark.parametrize("viewport", [{"width": 1400, "height": 900}, {"width": 1920, "height": 1080}])
def test_runs_table_fits_its_panel(gcs: Gcs, open_page: Callable[..., Any], viewport: dict[str, int]) -> None:
    gcs.mission.reset()
    gcs.mission.runs = [  # ids as the real engine names them (server.evaluation.records.new_run_id)
        {"id": f"run-20261217-0{i}5901-123", "started": f"2026-12-17 0{i}:59:01", "duration_s": 125.0 + i,
         "mean_dtw_m": 1.23, "redetections": 12}
        for i in range(9, 3, -1)
    ]  # fmt: skip
    page = open_page(gcs, viewport=viewport)
    rows = page.locator('[data-testid="runs"] tbody tr')
    expect(rows).to_have_count(6, timeout=10_000)
    page.locator('[data-testid="runs"]').scroll_into_view_if_needed()
    fit = page.evaluate(
        """() => { const t = document.querySelector('[data-testid="runs"]'), p = t.closest('.panel');
        const pr = p.getBoundingClientRect(), cells = [...t.querySelectorAll('th, td')];
        return {overflow: t.scrollWidth - t.clientWidth, panelRight: pr.right,
                maxRight: Math.max(...cells.map((c) => c.getBoundingClientRect().right)),
                cut: cells.filter((c) => c.cellIndex > 0 && c.scrollWidth > c.clientWidth)
                  .map((c) => c.textContent)}; }"""
    )
    assert fit["overflow"] <= 0, fit
    assert fit["maxRight"] <= fit["panelRight"], fit
    assert fit["cut"] == [], f"cells cut off (only the run id may be): {fit}"
    expect(rows.first.get_by_test_id("replay")).to_be_in_viewport()
    screenshot(page, f"runs-{viewport['width']}x{viewport['height']}")


@pytest.mark.parametrize("viewport", [{"width": 1400, "height": 900}, {"width": 1920, "height": 1080}])
def test_the_top_bar_shows_every_chip_whole(
    gcs: Gcs, open_page: Callable[..., Any], viewport: dict[str, int]
) -> None:
    """The longest values a flight shows (PX4's longest mode name, a stop reason) are not cut off."""
    gcs.mission.reset()
    gcs.mission._vehicle.update(armed=True, in_air=True, flight_mode="RETURN_TO_LAUNCH")
    gcs.mission.offboard_reason = "flight mode changed to RETURN_TO_LAUNCH by another controller"
    page = open_page(gcs, viewport=viewport)
    expect(page.get_by_test_id("offboard-state")).to_contain_text("another controller", timeout=10_000)
    expect(page.get_by_test_id("flight-mode")).to_have_text("mode: RETURN_TO_LAUNCH")
    fit = page.evaluate(
        """() => [...document.querySelectorAll('.bar .chip')].map((c) => {
             const r = c.getBoundingClientRect();
             return {id: c.id, text: c.textContent, cut: c.scrollWidth > c.clientWidth,
                     inside: r.left >= 0 && r.right <= window.innerWidth}; })"""
    )
    assert [c for c in fit if c["cut"] or not c["inside"]] == [], fit
    expect(page.get_by_test_id("video")).to_be_in_viewport()  # the bar grew, the video still shows
    screenshot(page, f"bar-{viewport['width']}x{viewport['height']}")


def test_an_engaged_offboard_on_stale_target_data_says_the_drone_holds(
    gcs: Gcs, open_page: Callable[..., Any]
) -> None:
    """Engaged while the watchdog streams zero velocity (target data older than flight.stale_after_s): the
    chip says so in amber and how old the data is, whole; fresh data again turns it back to green."""
    gcs.mission.reset()
    gcs.mission._vehicle.update(armed=True, in_air=True, flight_mode="OFFBOARD")
    gcs.mission._engaged = True
    gcs.mission.offboard_data_age_s = 12.4
    page = open_page(gcs, viewport={"width": 1400, "height": 900})
    chip = page.get_by_test_id("offboard-state")
    expect(chip).to_have_text("offboard: engaged, holding: data 12.4 s old", timeout=10_000)
    expect(chip).to_have_class(re.compile(r"\bwarn\b"))
    assert chip.evaluate("(c) => c.scrollWidth <= c.clientWidth"), "the chip's text is cut off"
    gcs.mission.offboard_data_age_s = None
    expect(chip).to_have_text("offboard: engaged", timeout=10_000)
    expect(chip).to_have_class(re.compile(r"\bok\b"))
