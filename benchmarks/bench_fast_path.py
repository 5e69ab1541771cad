"""The fast path's tracker configurations: accuracy on real footage and simulator video, and cost per frame.

Each configuration is a `server.pipeline.track.BoxTracker` (CSRT) with a target size bound and CSRT
parameter overrides. Scored, each configuration on the same frames in the same run:
- real footage (benchmarks/real_footage.py, `make bench-data`): the tracker alone from the first frame's
  truth box, every frame; a failed update answers "not found". Success AUC per sequence (the long-term
  toolkit's, server/evaluation/longterm.py) and its mean over the split. Choose on `dev`; `--heldout` adds
  the held-out sequences, to be read only for the configuration chosen on dev;
- simulator video: apriltag_sine and turtle_sine as a following drone sees them through tar-sim's sensor
  camera and its H.264 link (2 Mbit/s), with two 11-degree pitch steps (a braking and a start, at the
  simulator's attitude-loop lag), tracked on every frame and on every second frame (a fast path that
  falls behind a 30 fps camera): mean IoU with the truth and the updates that reported a failure while
  the target was in view (false failures: each one becomes a search in the session);
- ms per update (median over every real-footage update), and its ratio to the first configuration's.

Prints a markdown table. Usage: python benchmarks/bench_fast_path.py [--configs a,b] [--heldout] [--frames N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from real_footage import check_files, load_truth, sequences

from server.evaluation.longterm import SequenceRecord, success_auc
from server.pipeline.track import BoxTracker, CsrtOptions, iou
from server.pipeline.types import Box
from tests.pipeline.sim_scenes import h264_roundtrip, sim_sequence

CONFIGS: dict[str, tuple[int, CsrtOptions, bool]] = {  # max side px, CSRT overrides, stabilise
    "side64": (64, {}, False),
    "side64 scales17": (64, {"number_of_scales": 17}, False),
    "side96": (96, {}, False),
    "side64 stab": (64, {}, True),
    "side64 scales17 stab": (64, {"number_of_scales": 17}, True),
    "side96 stab": (96, {}, True),
    "side96 scales17 stab": (96, {"number_of_scales": 17}, True),
    "side48 stab": (48, {}, True),
    "side64 admm2 stab": (64, {"admm_iterations": 2}, True),
    "side64 scalearea256 stab": (64, {"scale_model_max_area": 256.0}, True),
}
SIM_SCENARIOS = ("apriltag_sine", "turtle_sine")
SIM_STEPS = ((4.0, 11.0), (6.0, -11.0))  # (scenario time s, pitch change deg)


def track(
    frames: list[np.ndarray], first: Box, side: int, options: CsrtOptions, stabilise: bool, every: int = 1
) -> tuple:
    """(per frame box or None: frames skipped repeat the last answer, ms per update, failure flags)."""
    tracker = BoxTracker("csrt", max_side_px=side, csrt_options=options, stabilise=stabilise)
    tracker.init(frames[0], first)
    boxes: list[Box | None] = [first]
    ms: list[float] = []
    failed: list[bool] = [False]
    for i in range(1, len(frames)):
        if i % every:
            boxes.append(boxes[-1])
            failed.append(False)
            continue
        t0 = time.perf_counter()
        ok, box = tracker.update(frames[i])
        ms.append((time.perf_counter() - t0) * 1e3)
        boxes.append(box if ok else None)
        failed.append(not ok)
    return boxes, ms, failed


def real_rows(seqs: list, root: Path, frames: int, configs: list[str]) -> dict[str, dict]:
    """Per configuration: {"auc": {sequence: AUC}, "ms": [...]} on the real-footage sequences."""
    out: dict[str, dict] = {c: {"auc": {}, "ms": []} for c in configs}
    for seq in seqs:
        images = list(seq.frames(root, frames))
        truth = seq.truth[: len(images)]
        for c in configs:
            boxes, ms, _ = track(images, Box(*truth[0]), *CONFIGS[c])
            found = [b.as_list() if b else None for b in boxes[1:]]
            rec = SequenceRecord.from_frames(truth[1:], found, [None] * len(found), seq.fps)
            out[c]["auc"][seq.name] = success_auc(rec)
            out[c]["ms"] += ms
        print(f"  {seq.name} done", file=sys.stderr, flush=True)
    return out


def sim_rows(frames: int, configs: list[str]) -> dict[str, dict[int, tuple[float, int, int]]]:
    """Per configuration and frame step: (mean IoU over visible frames, false failures, visible updates)."""
    out: dict[str, dict[int, list]] = {c: {1: [[], 0, 0], 2: [[], 0, 0]} for c in configs}
    for scenario in SIM_SCENARIOS:
        seq = list(sim_sequence(scenario, frames, alt_m=6.0, sensor=True, tilt_steps=SIM_STEPS))
        images = h264_roundtrip([im for im, _ in seq])
        truth = [b for _, b in seq]
        k0 = next(i for i, b in enumerate(truth) if b is not None)
        for c in configs:
            for every in (1, 2):
                boxes, _, failed = track(images[k0:], truth[k0], *CONFIGS[c], every=every)
                acc = out[c][every]
                for i, (b, t, f) in enumerate(zip(boxes, truth[k0:], failed, strict=True)):
                    if t is None or i == 0 or i % every:
                        continue
                    acc[0].append(iou(b, t))
                    acc[1] += f
                    acc[2] += 1
        print(f"  {scenario} done", file=sys.stderr, flush=True)
    return {c: {e: (float(np.mean(v[0])), v[1], v[2]) for e, v in d.items()} for c, d in out.items()}


def table(configs: list[str], real: dict[str, dict[str, dict]], sim: dict) -> list[str]:
    names = {split: list(next(iter(r.values()))["auc"]) for split, r in real.items()}
    head = ["config", "ms/update (ratio)"]
    for split in real:
        head += [f"{split} AUC %", *(f"{n}" for n in names[split])]
    head += ["sim IoU every / 2nd", "sim false failures every / 2nd"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    base = statistics.median(real["dev"][configs[0]]["ms"])
    for c in configs:
        ms = statistics.median(real["dev"][c]["ms"])
        cells = [c, f"{ms:.1f} ({ms / base:.2f})"]
        for split, r in real.items():
            aucs = r[c]["auc"]
            cells.append(f"{100 * np.mean(list(aucs.values())):.1f}")
            cells += [f"{100 * aucs[n]:.1f}" for n in names[split]]
        s1, s2 = sim[c][1], sim[c][2]
        cells += [f"{s1[0]:.2f} / {s2[0]:.2f}", f"{s1[1]}/{s1[2]} / {s2[1]}/{s2[2]}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", default=",".join(CONFIGS), help="comma-separated, the first is the baseline")
    p.add_argument("--heldout", action="store_true", help="also score the held-out sequences")
    p.add_argument("--frames", type=int, default=300, help="frames per real sequence at most")
    p.add_argument("--sim-frames", type=int, default=240, help="frames per simulator sequence")
    args = p.parse_args(argv)
    configs = [c for c in args.configs.split(",") if c]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown:
        p.error(f"unknown config(s) {unknown}; known: {list(CONFIGS)}")
    truth = load_truth()
    root = check_files(truth)
    t0 = time.monotonic()
    real = {}
    for split in ("dev", "heldout") if args.heldout else ("dev",):
        seqs = [s for s in sequences(truth) if s.split == split]
        real[split] = real_rows(seqs, root, args.frames, configs)
    sim = sim_rows(args.sim_frames, configs)
    print("\n".join(table(configs, real, sim)))
    print(f"\n{time.monotonic() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
