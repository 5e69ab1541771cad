"""Glass-to-glass latency to the operator's page: sim frame -> RTSP -> Mission -> WebSocket -> canvas paint.

Two paths, each measured in Debian's headless Chromium (Playwright) on the real page:
- `sim`: an in-process RTSP server (sim.rtsp, GStreamer) pushes bar-coded counter frames
  (`sim.pattern.pattern_frame`) and notes the wall time of each push; the real `server.mission.Mission`
  reads the stream and serves the page; the page, right after painting a frame (requestAnimationFrame),
  decodes the counter from the canvas pixels. Latency = paint wall time - push wall time (one machine,
  one clock). The split at the GCS's receipt (`capture_wall_ms` in the video header) is printed too.
- `scripted`: tests/web's ScriptedMission sends JPEGs stamped `capture_wall_ms`: the GCS -> browser
  part alone (WebSocket, JPEG decode, paint).

    .venv/bin/python benchmarks/bench_browser.py [--seconds 8] [--paths sim,scripted]

Prints a markdown table. Needs /usr/bin/chromium (apt `chromium`); no vehicle is needed (the engine keeps
running without its MAVLink link).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.latency import CounterSender, median_p95
from mavudp.link import free_udp_port
from server.app import create_app
from server.settings import load_settings
from sim.pattern import COUNTER_BITS, COUNTER_STRIP_PX
from sim.rtsp import RtspServer
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, TOKEN, VIEWPORT, ServerThread, serve_scripted

# Runs in the page: after each paint, read the counter strip off the canvas (same rule as
# sim.pattern.read_counter: 2*BITS cells across, a bit is valid when its check cell is its complement).
PAINT_HOOK = """
window.tarPaints = [];
window.tarOnPaint = (header) => {
  const now = Date.now();
  const c = document.querySelector('[data-testid="video"]');
  const n = 2 * BITS, cell = Math.floor(c.width / n);
  const d = c.getContext("2d").getImageData(0, 4, n * cell, STRIP - 8).data;
  const rows = STRIP - 8, w = n * cell;
  let counter = 0, ok = true;
  const bit = (k) => {
    let sum = 0, cnt = 0;
    for (let y = 0; y < rows; y++)
      for (let x = k * cell + (cell >> 2); x < (k + 1) * cell - (cell >> 2); x++) {
        const i = 4 * (y * w + x); sum += d[i] + d[i + 1] + d[i + 2]; cnt += 3;
      }
    return sum / cnt > 127 ? 1 : 0;
  };
  for (let k = 0; k < BITS; k++) {
    const b = bit(k);
    if (b === bit(BITS + k)) ok = false;
    counter |= b << k;
  }
  window.tarPaints.push([ok ? counter : -1, now, header.capture_wall_ms || null]);
};
""".replace("BITS", str(COUNTER_BITS)).replace("STRIP", str(COUNTER_STRIP_PX))


@dataclass
class Row:
    path: str
    latencies_ms: list[float]
    frames: int
    unreadable: int
    seconds: float


def record_paints(browser: Any, url: str, seconds: float, warmup_s: float = 2.0) -> list[list[float]]:
    """Open the page, wait for video, then collect [counter, paint ms, capture ms] for `seconds`."""
    ctx = browser.new_context(viewport=VIEWPORT)
    page = ctx.new_page()
    page.add_init_script(PAINT_HOOK)
    page.goto(f"{url}/?token={TOKEN}")
    page.wait_for_function("window.tarStats.frames >= 3", timeout=60_000)
    page.wait_for_timeout(warmup_s * 1000)
    page.evaluate("window.tarPaints.length = 0")
    page.wait_for_timeout(seconds * 1000)
    paints = page.evaluate("window.tarPaints.slice()")
    ctx.close()
    return paints


def measure_sim(browser: Any, seconds: float) -> list[Row]:
    """The real engine on a real RTSP stream: push -> paint, and push -> GCS receipt."""
    from server.mission import Mission

    with (
        RtspServer(width=640, height=480, fps=30.0, port=0) as rtsp,
        CounterSender(rtsp, clock=lambda: time.time() * 1000.0) as sender,
    ):
        runs = tempfile.mkdtemp(prefix="tar-bench-runs-")
        settings = load_settings(
            connection={"video_url": rtsp.url, "mavlink_url": f"udpin://127.0.0.1:{free_udp_port()}"},
            server={"runs_dir": runs},
        )
        app = create_app(settings, mission_factory=lambda s: Mission(s, viz=False), token=TOKEN)
        server = ServerThread(app)
        server.start(timeout_s=60.0)
        try:
            paints = record_paints(browser, server.url, seconds)
        finally:
            server.stop()
    total, to_gcs, bad = [], [], 0
    for counter, paint_ms, capture_ms in paints:
        sent = sender.sent.get(int(counter)) if counter >= 0 else None
        if sent is None:
            bad += 1
            continue
        total.append(paint_ms - sent)
        if capture_ms is not None:
            to_gcs.append(capture_ms - sent)
    return [
        Row("sim frame -> browser paint (RTSP, Mission, WebSocket)", total, len(paints), bad, seconds),
        Row("  of which sim frame -> GCS receipt", to_gcs, len(paints), bad, seconds),
    ]


def measure_scripted(browser: Any, seconds: float) -> list[Row]:
    """The GCS -> browser part alone (ScriptedMission stamps capture_wall_ms when it sends)."""
    server, gcs = serve_scripted()
    try:
        paints = record_paints(browser, gcs.url, seconds)
    finally:
        server.stop()
    lat = [p - c for _, p, c in paints if c is not None]
    return [
        Row("GCS send -> browser paint (scripted mission)", lat, len(paints), len(paints) - len(lat), seconds)
    ]


def table(rows: list[Row]) -> str:
    out = [
        "Browser glass-to-glass latency, 640x480 @ 30 fps, headless Chromium (after a 2 s warm-up)",
        "",
        "| path | median ms | p95 ms | painted fps | frames | unreadable |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r.path} | {median_p95(r.latencies_ms)} | {r.frames / r.seconds:.1f} "
            f"| {r.frames} | {r.unreadable} |"
        )
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="measured seconds per path")
    parser.add_argument("--paths", default="sim,scripted", help="comma list of: sim, scripted")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    rows: list[Row] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for path in args.paths.split(","):
            rows += {"sim": measure_sim, "scripted": measure_scripted}[path.strip()](browser, args.seconds)
        browser.close()
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
