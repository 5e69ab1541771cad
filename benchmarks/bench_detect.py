"""Re-detection after the object reappears: `quick` (no SAM) vs `guided` vs `everything` on the same frames.

A scenes.sequence (real photos, 640x480): the target (a cat) moves among distractors and is hidden by an
occluder for a while. The query is a click on the target in frame 0. Each frame after the occlusion is a
re-detection attempt on a cold frame cache (both encoders run, as on a fresh live frame); a detection
counts when its similarity reaches what TrackSession's search would accept after acquiring the target on
frame 0 (TrackPolicy.accept_similarity of the calibration from frame 0: the clicked region against the
boxes around and away from it), and a hit is a first such detection with IoU >= 0.5 against the target's
true box. "first hit" simulates the worker loop: from the reappearance, the worker takes the latest 30 fps
frame, detects, and repeats until a hit.
Frames while hidden measure the cost of a miss, how often guided mode still ran SAM (a similarity peak
above its floor) and false detections.

Prints a markdown table. Usage: python benchmarks/bench_detect.py [--frames N] [--config PATH]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.factory import build_detector
from server.pipeline.calibration import ScoreModel
from server.pipeline.candidates import negatives
from server.pipeline.detect import Detector
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import appearance_crop, quick_find
from server.pipeline.track import iou
from server.pipeline.types import Box, Click, Frame
from server.settings import load_settings
from tests.pipeline import scenes

FPS = 30.0


def attempt(
    det: Detector,
    frame: Frame,
    q: np.ndarray,
    truth: Box | None,
    accept: float,
    anchor: np.ndarray | None = None,
) -> tuple[float, bool, bool]:
    """One cold re-detection, detections below `accept` dropped. Returns (seconds, hit, false detection).

    With `anchor` (a grey crop of the target from frame 0) it is a quick pass (quickfind, no SAM) as the
    session runs five of every six search passes once it knows the target's appearance.
    """
    det.reset()
    t0 = time.perf_counter()
    if anchor is not None:
        quick = quick_find(det, frame, q[0], anchor, accept)
        boxes = [quick.box] if quick is not None else []
    else:
        boxes = [d.box for d in det.detect(frame, q) if d.score >= accept]
    dt = time.perf_counter() - t0
    hit = bool(boxes) and truth is not None and iou(boxes[0], truth) >= 0.5
    return dt, hit, bool(boxes) and not hit


def first_hit_s(times: list[float], hits: list[bool]) -> float | None:
    """Worker loop from the reappearance: latest frame at each finish time, until a hit (None: never)."""
    t = 0.0
    while True:
        i = int(t * FPS)
        if i >= len(times):
            return None
        t += times[i]
        if hits[i]:
            return t


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _calibrated_accept(
    det: Detector, frame: Frame, box: Box, query: np.ndarray, policy: TrackPolicy
) -> float:
    """The search threshold a session has right after acquiring `box` on `frame` (its first samples)."""
    model = ScoreModel()
    model.add_positive(float(det.match_in_box(frame, query, box)))
    model.add_negatives(negatives(det, frame, box, query)[0])
    return policy.accept_similarity(model.snapshot())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="re-detection frames after the occlusion")
    ap.add_argument("--hidden", type=int, default=4, help="frames measured while the target is hidden")
    ap.add_argument("--config", help="settings YAML")
    args = ap.parse_args()

    occl = (5, 5 + 45)
    n = occl[1] + args.frames
    seq = list(scenes.sequence(n, target="cat", occlusion=occl, target_height_px=150, seed=1))
    settings = load_settings(args.config)
    det = build_detector(settings)
    img0, box0 = seq[0]
    cx, cy = box0.center
    q = det.encode(Frame(img0, 0, 0.0), Click(cx, cy)).descriptor[None, :]
    accept = _calibrated_accept(
        det, Frame(img0, 0, 0.0), box0, q[0], TrackPolicy.from_settings(settings.vision)
    )

    rows = []
    stats: dict[str, dict[str, float]] = {}
    anchor = appearance_crop(img0, box0)
    for mode in ("quick", "guided", "everything"):
        det.proposals = "guided" if mode == "quick" else mode
        pass_anchor = anchor if mode == "quick" else None
        times, hits = [], []
        for i in range(occl[1], n):
            img, truth = seq[i]
            dt, hit, _ = attempt(det, Frame(img, i, i / FPS), q, truth, accept, pass_anchor)
            times.append(dt)
            hits.append(hit)
        hidden_t, false_hits, sam_runs = [], 0, 0
        for i in range(occl[0] + 10, occl[0] + 10 + args.hidden):
            img, _ = seq[i]
            dt, _, false = attempt(det, Frame(img, i, i / FPS), q, None, accept, pass_anchor)
            hidden_t.append(dt)
            false_hits += false
            sam_runs += "embed" in det.last_timings_ms
        fh = first_hit_s(times, hits)
        med = statistics.median(times)
        stats[mode] = {"median": med, "hit": sum(hits) / len(hits)}
        rows.append(
            f"| {mode} | {len(times)} | {med * 1e3:.0f} | {pct(times, 95) * 1e3:.0f} | "
            f"{sum(hits) / len(hits):.2f} | {'never' if fh is None else f'{fh * 1e3:.0f}'} | "
            f"{statistics.median(hidden_t) * 1e3:.0f} | {sam_runs}/{len(hidden_t)} | "
            f"{false_hits}/{len(hidden_t)} |"
        )

    print(f"## Re-detection after reappearance (640x480, cold frame cache, accept >= {accept:.2f})\n")
    print(
        "| proposals | frames | median ms | p95 ms | hit rate (IoU>=0.5) | first hit ms | "
        "hidden median ms | hidden SAM runs | false detections |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    ratio = stats["everything"]["median"] / stats["guided"]["median"]
    print(
        f"\neverything/guided median ratio: {ratio:.2f}x (goal >= 3x); guided median "
        f"{stats['guided']['median']:.2f} s (goal <= 1.0 s); hit rates guided {stats['guided']['hit']:.2f}, "
        f"everything {stats['everything']['hit']:.2f} (goal: guided >= everything)"
    )
    print(
        f"guided/quick median ratio: {stats['guided']['median'] / stats['quick']['median']:.2f}x; quick hit "
        f"rate {stats['quick']['hit']:.2f} (quick passes run no SAM: a miss falls to the sixth, full pass)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
