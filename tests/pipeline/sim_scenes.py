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
from dataclasses import replace
from fractions import Fraction

import av
import numpy as np

from server.pipeline.types import Box
from sim.camera import DronePose, PinholeCamera, Renderer
from sim.scenario import load_scenario
from sim.sensor import SensorCamera
from sim.world import World


def _lagged(dt_s: float, tau_s: float) -> float:
    """Fraction of a step reached dt_s after it through a first-order lag tau_s (0 before the step)."""
    if dt_s < 0.0:
        return 0.0
    return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)


def h264_roundtrip(images: list[np.ndarray], fps: float = 30.0, kbps: int = 2048) -> list[np.ndarray]:
    """The images after tar-sim's video link: x264 ultrafast/zerolatency, no B-frames, a keyframe a second,
    CBR at `kbps` (sim.rtsp's encoder settings), decoded by FFmpeg's H.264 decoder as the GCS's reader does.
    HxWx3 uint8 RGB in and out, same count and order."""
    enc = av.CodecContext.create("libx264", "w")
    enc.height, enc.width = images[0].shape[:2]
    enc.pix_fmt, enc.time_base, enc.bit_rate = "yuv420p", Fraction(1, round(fps)), kbps * 1000
    enc.options = {
        "preset": "ultrafast",
        "tune": "zerolatency",
        "bframes": "0",
        "g": str(round(fps)),
        "threads": "1",  # as sim.rtsp's x264enc; several threads also make the bitstream vary run to run
        "x264-params": f"vbv-maxrate={kbps}:vbv-bufsize={kbps}:nal-hrd=cbr",
    }
    dec = av.CodecContext.create("h264", "r")
    out: list[np.ndarray] = []
    frames = [av.VideoFrame.from_ndarray(im, format="rgb24").reformat(format="yuv420p") for im in images]
    for i, vf in enumerate([*frames, None]):
        if vf is not None:
            vf.pts = i
        for packet in enc.encode(vf):
            out += [f.to_ndarray(format="rgb24") for f in dec.decode(packet)]
    out += [f.to_ndarray(format="rgb24") for f in dec.decode(None)]
    if len(out) != len(images):
        raise RuntimeError(f"H.264 round trip gave {len(out)} frames for {len(images)}")
    return out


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
    sensor: bool = False,
    distortion_k1: float | None = None,
    tilt_steps: tuple[tuple[float, float], ...] = (),
    tilt_tau_s: float = 1.0 / 6.5,
) -> Iterator[tuple[np.ndarray, Box | None]]:
    """Render n frames of a scenario as seen by a following drone.

    Args:
        scenario: scenario name or path (sim.scenario.load_scenario).
        n: number of frames.
        fps: frame rate, Hz.
        t0_s: scenario time of the first frame, s.
        alt_m, lag_s, sway: the follower (see `follow_poses`).
        seed: the renderer's noise seed.
        sensor: render through tar-sim's SensorCamera (blur, exposure, noise...) instead of the clean render.
        distortion_k1: the sensor camera's lens (SensorSpec.distortion_k1; None: the scenario's).
        tilt_steps: (scenario time s, pitch change deg) pairs: the drone pitches by that much from then on,
            as after a velocity step (a braking or a start); the tilt follows with `tilt_tau_s`, the
            simulator's attitude loop (sim.dynamics.Limits.attitude_tau_s; 0: at once).

    Yields:
        (HxWx3 uint8 RGB image, the target's truth Box, or None when it is out of view or hidden).
    """
    sc = load_scenario(scenario)
    world = World(sc, grayscale=sc.camera.grayscale)
    pinhole = PinholeCamera(sc.camera)
    spec = sc.camera.sensor
    if distortion_k1 is not None:
        spec = spec.model_copy(update={"distortion_k1": distortion_k1})
    renderer: Renderer | SensorCamera = (
        SensorCamera(world, pinhole, spec, sc.lighting, seed=seed)
        if sensor
        else Renderer(world, pinhole, seed=seed)
    )
    times = t0_s + np.arange(n) / fps
    for t, pose in zip(times, follow_poses(world, times, alt_m=alt_m, lag_s=lag_s, sway=sway), strict=True):
        extra = sum(d * _lagged(float(t) - t_step, tilt_tau_s) for t_step, d in tilt_steps)
        if extra:
            pose = replace(pose, pitch_deg=pose.pitch_deg + extra)
        image, view = renderer.render(pose, float(t))
        box = Box(*view.target_box) if view.visible and view.target_box is not None else None
        yield image, box
