"""Render speed of the simulator's camera at its scenario size (640x480), one OpenCV thread.

For each scenario: a drone following a path over the moving target (5 m up, yawing slowly, rolling and
pitching a few degrees), rendered frame by frame as tar-sim does, by the clean camera (`--camera clean`:
sim.camera.Renderer) and by the sensor camera (the default: sim.sensor.SensorCamera, with each stage's
median time: scene = the plain render, light = lighting + auto-exposure metering, blur, shutter = rolling
shutter, lens = radial distortion (a remap from the larger canvas), expose = light x vignetting x gain +
shot/read noise, truth = the target's View, out = the RGB copy handed to the stream). Prints a markdown
table in ms per frame; the first frames (warm-up) are not counted.

    .venv/bin/python benchmarks/bench_render.py [--frames N] [--scenario NAME ...]
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from sim.camera import DronePose, PinholeCamera, Renderer
from sim.scenario import load_scenario, scenario_names
from sim.sensor import SensorCamera
from sim.world import World

STAGES = ("scene", "light", "blur", "shutter", "lens", "expose", "truth", "out")
WARM_UP = 10


def _pose(world: World, t: float) -> DronePose:
    n, e, _ = world.target_pose(t)
    return DronePose(n - 0.5 * math.cos(t), e + 0.5 * math.sin(t), -5.0, (10.0 * t) % 360.0,
                     2.0 + 2.0 * math.sin(3.0 * t), -3.0 + 2.0 * math.cos(2.0 * t))  # fmt: skip


def bench(name: str, frames: int, fps: float = 30.0) -> dict[str, object]:
    """Median and p95 ms per frame of both cameras, and the sensor camera's stage medians, for a scenario."""
    sc = load_scenario(name)
    world = World(sc, grayscale=sc.camera.grayscale)
    clean = Renderer(world, PinholeCamera(sc.camera))
    sensor = SensorCamera(world, PinholeCamera(sc.camera), sc.camera.sensor, sc.lighting)
    times: dict[str, list[float]] = {"clean": [], "sensor": []}
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    for i in range(frames + WARM_UP):
        t = i / fps
        pose = _pose(world, t)
        for label, cam in (("clean", clean), ("sensor", sensor)):
            start = time.perf_counter()
            cam.render(pose, t)
            if i >= WARM_UP:
                times[label].append((time.perf_counter() - start) * 1000.0)
        if i >= WARM_UP:
            for s in STAGES:
                stages[s].append(sensor.stage_ms.get(s, 0.0))
    size = f"{sc.camera.width}x{sc.camera.height}" + (" grey" if sc.camera.grayscale else "")
    out: dict[str, object] = {"name": name, "size": size}
    for label, ms in times.items():
        out[label] = (float(np.median(ms)), float(np.percentile(ms, 95)))
    out["stages"] = {s: float(np.median(v)) for s, v in stages.items()}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--scenario", nargs="*", default=None, help="scenario names (default: all)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"## Render speed (1 OpenCV thread, {args.frames} frames each, ms per frame)\n")
    print("| scenario | image | clean median | clean p95 | sensor median | sensor p95 | "
          + " | ".join(STAGES) + " |")  # fmt: skip
    print("|---|---|" + "---:|" * (4 + len(STAGES)))
    for name in args.scenario or scenario_names():
        r = bench(name, args.frames)
        (cm, cp), (sm, sp) = r["clean"], r["sensor"]  # type: ignore[misc]
        st = " | ".join(f"{r['stages'][s]:.2f}" for s in STAGES)  # type: ignore[index]
        print(f"| {name} | {r['size']} | {cm:.2f} | {cp:.2f} | {sm:.2f} | {sp:.2f} | {st} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
