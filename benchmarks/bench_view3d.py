"""What the embedded viser 3D view costs Chromium: CPU of the browser's processes with the view running,
paused and never loaded, on the real page (headless Debian Chromium, software WebGL = SwiftShader).

The page is served with tests/web's ScriptedMission (640x480 JPEG video at 30 fps, state at 15 Hz) and a
real `server.viz.Scene3D`, which a thread feeds at 15 Hz, as the mission's publish loop does, with a drone
following a target on apriltag_sine's path (0.4 m/s north, +-1.5 m sine east). Per scene setting:

- `never loaded`: the page as it opens where WebGL is software (the 3D view paused, iframe empty);
- `running`: after the page's "Run 3D view";
- `paused`: after its pause button (the iframe hidden, still loaded).

CPU is user+system seconds of every Chromium process under this one (browser, renderers, GPU process)
over the window, as % of one core; the GPU process (where SwiftShader draws) is also given alone.

    .venv/bin/python benchmarks/bench_view3d.py [--seconds 10] [--configs default,before,static]

Prints a markdown table. Needs /usr/bin/chromium (apt `chromium`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.viz import Scene3D
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, VIEWPORT, serve_scripted

# Scene settings compared: `default` is Scene3D's; `before` sends every call with shadows and viser's
# default environment map, as the scene did before issue 12; `static` sends the first scene only.
CONFIGS: dict[str, dict[str, float]] = {
    "default": {},
    "static": {"max_hz": 1e-3},
    "before": {"max_hz": 1000.0, "move_m": 0.0, "turn_deg": 0.0},
}


@dataclass
class Row:
    config: str
    view: str
    chromium_pct: float
    gpu_pct: float
    gcs_pct: float
    sends_hz: float
    painted_fps: float


class Feeder:
    """Calls scene.update() at 15 Hz with a drone 0.5 m behind a target on apriltag_sine's path."""

    def __init__(self, scene: Scene3D) -> None:
        self.scene = scene
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(1.0 / 15.0):
            t = time.monotonic() - t0
            north = -6.0 + (0.4 * t) % 12.0
            target = (north, 1.5 * math.sin(2 * math.pi * north / 6.0), 0.0)
            self.scene.update((target[0] - 0.5, target[1], -6.0), 0.0, target, camera_pitch_deg=-90.0)

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)


def chromium_cpu() -> tuple[dict[int, float], dict[int, bool]]:
    """user+system CPU seconds of each Chromium process under this one, and whether it is the GPU process."""
    cpu: dict[int, float] = {}
    gpu: dict[int, bool] = {}
    for p in psutil.Process(os.getpid()).children(recursive=True):
        try:
            if "chrom" not in p.name():
                continue
            t = p.cpu_times()
            cpu[p.pid] = t.user + t.system
            gpu[p.pid] = "--type=gpu-process" in " ".join(p.cmdline())
        except psutil.Error:
            continue
    return cpu, gpu


def measure(page: Any, scene: Scene3D, config: str, view: str, seconds: float) -> Row:
    """CPU of Chromium and of this process (the GCS side: app + viser) over `seconds`.

    The page's painted frames are counted against the page's own clock: while the view renders, the
    page's main thread (which the same-site viser iframe shares) may answer an evaluate only seconds later.
    """
    me = psutil.Process(os.getpid())
    frames_js = "[window.tarStats.frames, performance.now()]"
    f0, pt0 = page.evaluate(frames_js)
    c0, _ = chromium_cpu()
    t0, s0, m0 = time.monotonic(), scene.sends, sum(me.cpu_times()[:2])
    time.sleep(seconds)
    c1, gpu = chromium_cpu()
    dt, s1, m1 = time.monotonic() - t0, scene.sends, sum(me.cpu_times()[:2])
    f1, pt1 = page.evaluate(frames_js)
    used = {pid: c1[pid] - c0.get(pid, 0.0) for pid in c1}
    return Row(
        config, view, 100 * sum(used.values()) / dt, 100 * sum(v for p, v in used.items() if gpu[p]) / dt,
        100 * (m1 - m0) / dt, (s1 - s0) / dt, 1000 * (f1 - f0) / (pt1 - pt0),
    )  # fmt: skip


def run_config(browser: Any, config: str, seconds: float) -> list[Row]:
    """One scene setting: never loaded, running, paused, each measured for `seconds`."""
    scene = Scene3D(port=0, **CONFIGS[config])
    if config == "before":
        scene.server.scene.configure_default_lights(enabled=True, cast_shadow=True)
        scene.server.scene.configure_environment_map("warehouse")
    server, gcs = serve_scripted(viser_url=scene.url)
    rows: list[Row] = []
    try:
        with Feeder(scene):
            ctx = browser.new_context(viewport=VIEWPORT)
            page = ctx.new_page()
            page.goto(gcs.page_url)
            page.wait_for_function("window.tarStats.frames >= 10 && window.tarStats.view3d", timeout=60_000)
            if not page.evaluate("window.tarStats.view3d.software"):
                print(f"note: WebGL is not software here: {page.evaluate('window.tarStats.view3d')}")
            page.wait_for_timeout(2000)
            if page.get_by_test_id("viser-run").is_visible():
                rows.append(measure(page, scene, config, "never loaded", seconds))
                page.get_by_test_id("viser-run").click()
            inner = page.frame_locator('[data-testid="viser"]').locator("canvas").first
            inner.wait_for(state="attached", timeout=30_000)
            page.wait_for_timeout(4000)  # viser's first scene upload and shader compiles
            rows.append(measure(page, scene, config, "running", seconds))
            page.get_by_test_id("viser-toggle").click()
            page.wait_for_timeout(2000)
            rows.append(measure(page, scene, config, "paused", seconds))
            ctx.close()
    finally:
        server.stop()
        scene.stop()
    return rows


def table(rows: list[Row], seconds: float) -> str:
    out = [
        f"viser 3D view cost, headless Chromium, 1400x860 page, {seconds:.0f} s per row "
        "(% of one core; scene fed at 15 Hz)",
        "",
        "| scene setting | 3D view | Chromium CPU % | of which GPU process % | bench process "
        "(GCS app + viser) % | sends to viser /s | video painted fps |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        out.append(
            f"| {r.config} | {r.view} | {r.chromium_pct:.0f} | {r.gpu_pct:.0f} | {r.gcs_pct:.0f} "
            f"| {r.sends_hz:.1f} | {r.painted_fps:.1f} |"
        )
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measured seconds per row")
    parser.add_argument("--configs", default="default,before", help=f"comma list of: {', '.join(CONFIGS)}")
    args = parser.parse_args()
    configs = [c.strip() for c in args.configs.split(",")]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        parser.error(f"unknown config(s) {unknown}: choose from {', '.join(CONFIGS)}")
    from playwright.sync_api import sync_playwright

    rows: list[Row] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for config in configs:
            rows += run_config(browser, config, args.seconds)
        browser.close()
    print(table(rows, args.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
