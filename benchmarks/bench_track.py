"""Fast path and end-to-end tracking costs at 640x480 on real-photo scenes.

- fast path ms/frame (median, p95) per tracker kind: BoxTracker.update on a moving, scaling target;
- acquisition latency: set_queries (a click) -> first TrackState in state tracking, with the real models,
  frames fed at 30 fps;
- process RSS after the models ran;
- `tar-gcs track --fast` on a 640x480 30 fps clip, wall time including start-up (a real process):
  real-time factor = clip duration / wall time (goal >= 1.5x).

Prints a markdown table. Usage: python benchmarks/bench_track.py [--frames N] [--runs N]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.pipeline.track import TRACKER_KINDS, BoxTracker
from server.pipeline.types import Click, Frame, TrackStatus
from tests.pipeline import scenes


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def fast_path(frames: list, kind: str) -> tuple[float, float]:
    """Median and p95 ms of BoxTracker.update over the sequence."""
    tracker = BoxTracker(kind)
    tracker.init(frames[0][0], frames[0][1])
    ms = []
    for image, _ in frames[1:]:
        t0 = time.perf_counter()
        tracker.update(image)
        ms.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ms), _pct(ms, 95)


def acquisition(frames: list, runs: int) -> list[float]:
    """Seconds from set_queries to the first tracking state, frames at 30 fps, real models."""
    from server.pipeline.detect import build_detector
    from server.pipeline.session import TrackSession
    from server.settings import load_settings

    detector = build_detector(load_settings())
    out = []
    for run in range(runs):
        detector.reset()
        with TrackSession(detector) as session:
            start = time.monotonic()
            session.set_queries([Click(*frames[0][1].center)])
            for k in range(30 * 60):  # the clip loops; give up after a minute
                image = frames[k % len(frames)][0]
                state = session.update(Frame(image, run * 10_000 + k, k / 30.0))
                if state.state == TrackStatus.TRACKING:
                    out.append(time.monotonic() - start)
                    break
                time.sleep(max(0.0, start + (k + 1) / 30.0 - time.monotonic()))
    return out


def cli_realtime(n: int) -> tuple[float, float]:
    """(clip seconds, wall seconds) of `tar-gcs track --fast` on an n-frame 30 fps clip."""
    frames = list(scenes.sequence(n, occlusion=(n // 3, n // 3 + 45)))
    with tempfile.TemporaryDirectory() as tmp:
        clip = scenes.write_clip(Path(tmp) / "clip.mp4", [image for image, _ in frames])
        b = frames[0][1]
        cmd = [str(Path(sys.executable).with_name("tar-gcs")), "track", str(clip), "--fast"]
        cmd += ["--box", f"{b.x0:g},{b.y0:g},{b.x1:g},{b.y1:g}", "--jsonl", str(Path(tmp) / "o.jsonl")]
        t0 = time.monotonic()
        subprocess.run(cmd, check=True, capture_output=True)
        return n / 30.0, time.monotonic() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150, help="frames per sequence")
    parser.add_argument("--runs", type=int, default=3, help="acquisition runs")
    args = parser.parse_args()
    frames = list(scenes.sequence(args.frames))
    rows = []
    for kind in TRACKER_KINDS:
        med, p95 = fast_path(frames, kind)
        rows.append((f"fast path {kind}", f"{med:.1f} ms", f"{p95:.1f} ms", "<= 16 ms median"))
    acq = acquisition(frames, args.runs)
    if acq:
        rows.append(
            (
                "acquisition (click -> tracking)",
                f"{statistics.median(acq):.2f} s",
                f"{_pct(acq, 95):.2f} s",
                "<= 1.0 s",
            )
        )
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rows.append(("process peak RSS", f"{rss_mb:.0f} MB", "-", "<= 2048 MB"))
    clip_s, wall_s = cli_realtime(args.frames)
    rows.append(
        (
            "tar-gcs track --fast real-time factor",
            f"{clip_s / wall_s:.2f}x",
            f"{clip_s:.1f} s clip / {wall_s:.1f} s wall",
            ">= 1.5x",
        )
    )
    print("| measure | median | p95 / detail | goal |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
