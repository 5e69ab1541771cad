"""Fast path and end-to-end tracking costs at 640x480 on real-photo scenes and simulator renders.

- fast path ms/frame (median, p95) and mean IoU / median centre error against the truth, per tracker kind
  (csrt is the default), on a moving, scaling photo target and on simulator renders seen by a following
  drone (grey AprilTag and grey photographed cup on grass, colour cup among look-alikes);
- refind_near (the anchor placed beside a failed tracker's last box, on the fast path) ms per call, hits
  and false hits on simulator renders;
- acquisition latency: set_queries (a click) -> first TrackState in state tracking, with the real models,
  frames fed at 30 fps;
- process RSS after the models ran;
- `tar-gcs track --fast` on a 640x480 30 fps clip, wall time including start-up (a real process):
  real-time factor = clip duration / wall time (goal >= 1.5x).

Prints a markdown table. Usage: python benchmarks/bench_track.py [--frames N] [--runs N] [--fast-path-only]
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

from server.pipeline.track import TRACKER_KINDS, BoxTracker, iou
from server.pipeline.types import Click, Frame, TrackStatus
from tests.pipeline import scenes
from tests.pipeline.sim_scenes import sim_sequence

SIM_SCENES = ("apriltag_sine", "turtle_sine", "distractors")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def fast_path(frames: list, kind: str) -> tuple[float, float, float, float, int]:
    """BoxTracker.update over the sequence, initialised on the first truth box.

    Returns:
        (median ms, p95 ms, mean IoU, median centre error px, failures reported on visible frames).
    """
    tracker = BoxTracker(kind)
    tracker.init(frames[0][0], frames[0][1])
    ms, ious, centre_px, fails = [], [], [], 0
    for image, truth in frames[1:]:
        t0 = time.perf_counter()
        ok, box = tracker.update(image)
        ms.append((time.perf_counter() - t0) * 1e3)
        if truth is not None:
            fails += not ok
            ious.append(iou(box, truth))
            if box is not None:
                centre_px.append(float(np.hypot(*np.subtract(box.center, truth.center))))
    centre = statistics.median(centre_px) if centre_px else float("nan")
    return statistics.median(ms), _pct(ms, 95), float(np.mean(ious)), centre, fails


def fast_path_rows(sequences: dict[str, list]) -> list[tuple[str, str, str, str]]:
    """One table row per tracker kind and sequence."""
    rows = []
    for kind in TRACKER_KINDS:
        for name, frames in sequences.items():
            med, p95, mean_iou, centre, fails = fast_path(frames, kind)
            label = f"fast path {kind}{' (default)' if kind == 'csrt' else ''}, {name}"
            detail = f"p95 {p95:.1f} ms, IoU {mean_iou:.2f}, centre {centre:.1f} px, {fails} fails"
            rows.append((label, f"{med:.1f} ms", detail, "<= 16 ms median"))
    return rows


def refind_rows(sequences: dict[str, list]) -> list[tuple[str, str, str, str]]:
    """quickfind.refind_near (the fast path's answer to a tracker failure) on each simulator sequence: the
    anchor is the first truth box's crop, each call starts from the truth box 6 frames earlier (where a
    failed tracker last had it). Hit: IoU > 0.5 with the frame's truth; false: a hit on the grass three
    box widths to the right (grass; in `distractors` possibly a look-alike)."""
    from server.pipeline.quickfind import appearance_crop, refind_near
    from server.pipeline.types import Box

    rows = []
    for name in SIM_SCENES:
        frames = sequences[name]
        anchor = appearance_crop(frames[0][0], frames[0][1].grown(-0.2))
        ms, hits, tries, false = [], 0, 0, 0
        for i in range(6, len(frames), 3):
            (_, before), (image, now) = frames[i - 6], frames[i]
            if before is None or now is None or anchor is None:
                continue
            t0 = time.perf_counter()
            hit = refind_near(image, before, anchor)
            ms.append((time.perf_counter() - t0) * 1e3)
            tries += 1
            hits += hit is not None and iou(hit[1], now) > 0.5
            w = before.x1 - before.x0
            false += (
                refind_near(image, Box(before.x0 + 3 * w, before.y0, before.x1 + 3 * w, before.y1), anchor)
                is not None
            )
        if ms:
            away = f"placed 3 box widths away {false}/{tries}"
            detail = f"p95 {_pct(ms, 95):.1f} ms, hit {hits}/{tries}, {away}"
            label = f"refind_near after a tracker failure, {name}"
            rows.append((label, f"{statistics.median(ms):.1f} ms", detail, "<= 16 ms median"))
    return rows


def acquisition(frames: list, runs: int) -> list[float]:
    """Seconds from set_queries to the first tracking state, frames at 30 fps, real models."""
    from server.factory import build_detector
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
    parser.add_argument("--fast-path-only", action="store_true", help="only the per-tracker rows")
    args = parser.parse_args()
    frames = list(scenes.sequence(args.frames))
    sequences = {"photo": frames}
    sequences |= {name: list(sim_sequence(name, args.frames)) for name in SIM_SCENES}
    rows = fast_path_rows(sequences) + refind_rows(sequences)
    if args.fast_path_only:
        _print(rows)
        return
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
    _print(rows)


def _print(rows: list[tuple[str, str, str, str]]) -> None:
    print("| measure | median | p95 / detail | goal |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
