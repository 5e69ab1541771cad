"""Frame sequences rendered offline by the simulator's camera (no RTSP, no vehicle): a drone following.

The drone hovers `alt_m` above the target's position of `lag_s` ago (a follower lags behind) and sways:
its position wobbles by a few decimetres and it rolls and pitches a few degrees, as when it accelerates
after the target. The world, camera and target come from a scenario (`configs/scenarios/NAME.yaml`), so
the frames are what the GCS sees from `tar-sim` (grey AprilTag or photo on grass, down-looking camera).
Pixels: x right, y down; boxes XYXY pixels (server.pipeline.types.Box).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from server.pipeline.types import Box
from sim.camera import DronePose, PinholeCamera, Renderer
from sim.scenario import load_scenario
from sim.world import World


def follow_poses(
    world: World, times: np.ndarray, *, alt_m: float = 5.0, lag_s: float = 0.8, sway: float = 1.0
) -> list[DronePose]:
    """Drone poses of a lagging, swaying follower.

    Args:
        world: the simulated world (its target's motion is followed).
        times: (N,) scenario times, s.
        alt_m: height above the ground, m.
        lag_s: the drone is above where the target was this long ago, s.
        sway: scales the wobble (0: a perfectly steady drone); at 1 it is +-0.3 m and +-3 deg.

    Returns:
        One DronePose per time.
    """
    poses = []
    for t in times:
        n, e, _ = world.target_pose(max(0.0, float(t) - lag_s))
        w = 2.0 * math.pi * float(t)
        poses.append(
            DronePose(
                n=n + sway * 0.3 * math.sin(0.37 * w),
                e=e + sway * 0.3 * math.sin(0.23 * w + 1.0),
                d=-alt_m + sway * 0.2 * math.sin(0.11 * w),
                yaw_deg=sway * 4.0 * math.sin(0.07 * w),
                roll_deg=sway * 3.0 * math.sin(0.5 * w + 0.5),
                pitch_deg=sway * 3.0 * math.sin(0.41 * w),
            )
        )
    return poses


def sim_sequence(
    scenario: str = "apriltag_sine",
    n: int = 150,
    *,
    fps: float = 30.0,
    t0_s: float = 2.0,
    alt_m: float = 5.0,
    lag_s: float = 0.8,
    sway: float = 1.0,
    seed: int = 0,
) -> Iterator[tuple[np.ndarray, Box | None]]:
    """Render n frames of a scenario as seen by a following drone.

    Args:
        scenario: scenario name or path (sim.scenario.load_scenario).
        n: number of frames.
        fps: frame rate, Hz.
        t0_s: scenario time of the first frame, s.
        alt_m, lag_s, sway: the follower (see `follow_poses`).
        seed: the renderer's noise seed.

    Yields:
        (HxWx3 uint8 RGB image, the target's truth Box, or None when it is out of view or hidden).
    """
    sc = load_scenario(scenario)
    world = World(sc, grayscale=sc.camera.grayscale)
    renderer = Renderer(world, PinholeCamera(sc.camera), seed=seed)
    times = t0_s + np.arange(n) / fps
    for t, pose in zip(times, follow_poses(world, times, alt_m=alt_m, lag_s=lag_s, sway=sway), strict=True):
        image, view = renderer.render(pose, float(t))
        box = Box(*view.target_box) if view.visible and view.target_box is not None else None
        yield image, box
