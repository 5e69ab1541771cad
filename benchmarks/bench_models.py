"""Model stages on a 640x480 frame: SAM embed, one prompt, everything(), DINO features at 3 input sizes,
for the float32 and the int8 encoders (speed-up as a ratio measured in the same run).

Prints a markdown table of ms (median, p95) per stage and the process's peak RSS. The frame is a real
photo (skimage's chelsea) resized to 640x480. Usage:
``.venv/bin/python benchmarks/bench_models.py [--repeats N] [--config PATH]``.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import skimage.data

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.pipeline.errors import ModelError
from server.pipeline.models import load_describer, load_segmenter
from server.settings import load_settings

DINO_SIZES = ((224, 294), (336, 448), (448, 602))


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall times of `fn`, ms, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def p95(xs: list[float]) -> float:
    return float(np.percentile(xs, 95))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--config", type=Path, default=None)
    args = ap.parse_args(argv)
    settings = load_settings(args.config).models
    frame = np.ascontiguousarray(cv2.resize(skimage.data.chelsea(), (640, 480), interpolation=cv2.INTER_AREA))
    n = args.repeats
    rows: list[tuple[str, list[float]]] = []
    medians: dict[tuple[str, str], float] = {}
    for precision in ("fp32", "int8"):
        try:
            chosen = settings.model_copy(update={"precision": precision})
            seg, des = load_segmenter(chosen), load_describer(chosen)
        except ModelError as exc:
            print(f"bench_models: {exc}", file=sys.stderr)
            return 2
        emb = seg.embed(frame)
        rows.append((f"SAM embed (encoder) [{precision}]", timed(lambda seg=seg: seg.embed(frame), n)))
        medians[precision, "sam"] = statistics.median(rows[-1][1])
        for hw in DINO_SIZES:
            default = hw == des.input_size(frame.shape[:2])
            label = f"DINO features {hw[0]}x{hw[1]}{' (default)' if default else ''} [{precision}]"
            rows.append((label, timed(lambda hw=hw, des=des: des.features(frame, hw), n)))
            if default:
                medians[precision, "dino"] = statistics.median(rows[-1][1])
    rows += [
        ("SAM one point prompt (decoder)", timed(lambda: seg.point(emb, 280, 260), n * 3)),
        ("SAM everything() 8x6 grid + NMS", timed(lambda: seg.everything(emb), max(2, n // 3))),
    ]
    print(f"## Model stages, 640x480 frame, {settings.threads} onnxruntime threads\n")
    print("| stage | median ms | p95 ms | runs |")
    print("|---|---:|---:|---:|")
    for name, ts in rows:
        print(f"| {name} | {statistics.median(ts):.1f} | {p95(ts):.1f} | {len(ts)} |")
    speedup = {k: medians["fp32", k] / medians["int8", k] for k in ("sam", "dino")}
    sam, dino = speedup["sam"], speedup["dino"]
    print(f"\nint8 speed-up (fp32/int8 median): SAM encoder {sam:.2f}x, DINO {dino:.2f}x")
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
    print(f"\npeak RSS: {rss_mb:.0f} MB; everything() kept {len(seg.everything(emb))} masks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
