"""Glass-to-glass latency of the video path: RtspServer (GStreamer) -> loopback RTSP -> RtspSource (PyAV).

Each frame carries its counter as a bar code (`sim.pattern.pattern_frame`); the sender notes when it pushed
each counter, the reader decodes the counter from the received pixels, latency = received - pushed
(time.monotonic, one process). Compares the low-latency reader options with PyAV's defaults.

    .venv/bin/python benchmarks/bench_rtsp_latency.py [--seconds 5] [--size 640x480] [--fps 30]

Prints a markdown table.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.latency import CounterSender, median_p95
from server.pipeline.source import RtspSource
from sim.pattern import read_counter
from sim.rtsp import RtspServer


@dataclass
class Result:
    name: str
    latencies_ms: list[float]
    frames: int
    unreadable: int
    fps: float
    first_frame_s: float
    first_frame_age_ms: float


def measure(url: str, sender: CounterSender, *, low_latency: bool, seconds: float, warmup_s: float) -> Result:
    """Read url for warmup_s + seconds; latencies of the frames after the warm-up."""
    opened = time.monotonic()
    latencies: list[float] = []
    frames = unreadable = 0
    first_s = first_age_ms = float("nan")
    measured_from = float("inf")
    with RtspSource(url, low_latency=low_latency) as source:
        end = None
        while end is None or time.monotonic() < end:
            frame = source.read(timeout_s=5.0)
            if frame is None:
                break
            counter = read_counter(frame.image)
            latency_ms = (frame.received_monotonic - sender.sent.get(counter, np.nan)) * 1e3
            if end is None:
                first_s, first_age_ms = frame.received_monotonic - opened, latency_ms
                end = time.monotonic() + warmup_s + seconds
                measured_from = time.monotonic() + warmup_s
            if frame.received_monotonic < measured_from:
                continue
            frames += 1
            if counter is None or not np.isfinite(latency_ms):
                unreadable += 1
            else:
                latencies.append(latency_ms)
    name = "PyAV low-latency (nobuffer, low_delay, SLICE)" if low_latency else "PyAV defaults"
    return Result(name, latencies, frames, unreadable, frames / seconds, first_s, first_age_ms)


def table(results: list[Result], size: str, fps: float) -> str:
    rows = [
        f"RTSP glass-to-glass latency, loopback, {size} @ {fps:g} fps, TCP (after a 1 s warm-up)",
        "",
        "| reader | median ms | p95 ms | received fps | frames | unreadable | first frame after s "
        "| first frame age ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        rows.append(
            f"| {r.name} | {median_p95(r.latencies_ms)} | {r.fps:.1f} | {r.frames} "
            f"| {r.unreadable} | {r.first_frame_s:.2f} | {r.first_frame_age_ms:.0f} |"
        )
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measured seconds per reader")
    parser.add_argument("--size", default="640x480", help="WxH")
    parser.add_argument("--fps", type=float, default=30.0)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))
    results = []
    with (
        RtspServer(width=width, height=height, fps=args.fps, port=0) as server,
        CounterSender(server) as sender,
    ):
        for low_latency in (True, False):
            results.append(
                measure(server.url, sender, low_latency=low_latency, seconds=args.seconds, warmup_s=1.0)
            )
    print(table(results, args.size, args.fps))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
