"""Render speed of the simulator's camera at its scenario size (640x480), one OpenCV thread.

For each scenario: a drone following a path over the moving target (5 m up, yawing slowly), rendered
frame by frame as tar-sim does; prints a markdown table of ms per frame (median, p95) and the fps that
the median allows. The first frames (warm-up) are not counted.

    .venv/bin/python benchmarks/bench_render.py [--frames N]
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from sim.camera import DronePose, PinholeCamera, Renderer
from sim.scenario import load_scenario, scenario_names
from sim.world import World


def bench(name: str, frames: int, fps: float = 30.0) -> tuple[str, int, int, float, float, str]:
    sc = load_scenario(name)
    renderer = Renderer(World(sc, grayscale=sc.camera.grayscale), PinholeCamera(sc.camera))
    times = []
    for i in range(frames + 10):
        t = i / fps
        n, e, _ = renderer.world.target_pose(t)
        pose = DronePose(n - 0.5 * math.cos(t), e + 0.5 * math.sin(t), -5.0, (10.0 * t) % 360.0, 2.0, -3.0)
        start = time.perf_counter()
        renderer.render(pose, t)
        if i >= 10:
            times.append(time.perf_counter() - start)
    ms = np.array(times) * 1000.0
    size = f"{sc.camera.width}x{sc.camera.height}" + (" grey" if sc.camera.grayscale else "")
    return name, sc.camera.width, sc.camera.height, float(np.median(ms)), float(np.percentile(ms, 95)), size


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"## Render speed (1 OpenCV thread, {args.frames} frames each)\n")
    print("| scenario | image | median ms | p95 ms | fps at median |")
    print("|---|---|---:|---:|---:|")
    for name in scenario_names():
        name, _, _, med, p95, size = bench(name, args.frames)
        print(f"| {name} | {size} | {med:.2f} | {p95:.2f} | {1000.0 / med:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
