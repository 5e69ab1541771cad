"""Box drawn on the operator's page -> `tracking`, over N tries, through the real parts (issue 12's goal).

`tar-sim --scenario apriltag_sine` (its normal 12 m path, truth also to a JSONL file) and `tar-gcs serve`
as processes, the real page in Debian's Chromium (headless, software WebGL) with its viser 3D view
running, the drone armed and hovering at 6 m (through the API: only the box query is measured). Each try
waits until the tag is well inside the picture the page shows, drags a box around it there (the page
holds that picture during the drag and sends its frame index; the corners are that frame's truth box),
and times mouse-down -> the first /api/status answer (polled at 10 Hz) in `tracking`. It also records
whether the box ever went through `acquire_search` (an operator's box must never become a search) and the
IoU of the first tracked box with the truth box of that moment; then it clears the target and waits 2 s.

Prints a markdown table. Usage:
    python benchmarks/bench_page_query.py [--tries 10] [--hog]
`--hog` runs one busy-loop process per core beside everything (same priority), from before the GCS starts.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.sim_process import GcsProcess, SimProcess
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS
from tests.web.e2e_helpers import CpuHog, StatusSampler, TruthLog, draw_box, run_3d_view, wait_shown

TOKEN = "bench-page-token"
ALT_M = 6.0


def _inside(b: list[float] | None) -> bool:
    """Well inside the 640x480 view: >= 60 px from every edge (as the e2e test's operator draws)."""
    return bool(b) and b[0] > 60 and b[1] > 60 and b[2] < 580 and b[3] < 420  # type: ignore[index]


def one_try(page: object, sampler: StatusSampler, truth: TruthLog, url: str, headers: dict) -> dict:
    """Draw, time to `tracking`, clear. Returns {"s", "searched", "iou"} (s None: no tracking in 30 s)."""
    shown = wait_shown(page, truth, _inside, 60.0, "the tag well inside the view")
    t0 = sampler.now()
    draw_box(page, truth, shown)
    hit = None
    with contextlib.suppress(AssertionError):
        hit = sampler.wait(lambda r: r.track == "tracking", 30.0, "tracking")
    rows = [r for r in sampler.since(t0) if hit is None or r.t <= hit.t]
    out = {
        "s": None if hit is None else hit.t - t0,
        "searched": any(r.phase == "acquire_search" for r in rows),
        "iou": None if hit is None else hit.iou,
    }
    httpx.delete(url + "/api/target", headers=headers, timeout=5.0)
    sampler.wait(lambda r: r.track == "idle", 10.0, "the target cleared")
    time.sleep(2.0)
    return out


def run(tries: int) -> list[dict]:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="bench-page-") as tmp:
        truth = Path(tmp) / "truth.jsonl"
        with SimProcess("apriltag_sine", truth_file=truth) as sim:
            config = sim.gcs_config(Path(tmp), flight={"takeoff_alt_m": ALT_M})
            with GcsProcess(config, TOKEN) as gcs, sync_playwright() as p:
                sampler = StatusSampler(gcs.url, hz=10.0).start()
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                try:
                    page = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
                    page.goto(f"{gcs.url}/#token={TOKEN}")
                    run_3d_view(page)
                    ready = lambda r: (sampler.latest or {}).get("vehicle", {}).get("health_ok")  # noqa: E731
                    sampler.wait(ready, 30.0, "vehicle health ok")
                    for action in ("arm", "takeoff"):
                        httpx.post(f"{gcs.url}/api/flight/{action}", headers=gcs.headers, timeout=10.0)
                        time.sleep(1.0)
                    sampler.wait(lambda r: abs((r.alt_m or 0.0) - ALT_M) < 0.2, 40.0, "the drone at altitude")
                    models = lambda r: (sampler.latest or {})["track"]["models_ready"]  # noqa: E731
                    sampler.wait(models, 120.0, "the models loaded")
                    results, log = [], TruthLog(truth)
                    for i in range(tries):
                        r = one_try(page, sampler, log, gcs.url, gcs.headers)
                        print(f"  try {i + 1}: {r}", file=sys.stderr, flush=True)
                        results.append(r)
                    return results
                finally:
                    browser.close()
                    sampler.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=10)
    ap.add_argument("--hog", action="store_true", help="one busy-loop process per core beside everything")
    args = ap.parse_args()
    with CpuHog() if args.hog else contextlib.nullcontext():
        results = run(args.tries)
    times = [r["s"] for r in results if r["s"] is not None]
    ious = [r["iou"] for r in results if r["iou"] is not None]
    print(f"Box drawn on the page -> tracking, apriltag_sine, {args.tries} tries"
          f"{', one busy loop per core' if args.hog else ''}\n")  # fmt: skip
    print("| tries | reached tracking | median s | max s | went through a search | first IoU median |")
    print("|---:|---:|---:|---:|---:|---:|")
    med = f"{statistics.median(times):.2f}" if times else "-"
    top = f"{max(times):.2f}" if times else "-"
    iou = f"{statistics.median(ious):.2f}" if ious else "-"
    searched = sum(r["searched"] for r in results)
    print(f"| {len(results)} | {len(times)} | {med} | {top} | {searched} | {iou} |")
    print("\nper try (s): " + ", ".join("-" if r["s"] is None else f"{r['s']:.2f}" for r in results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
