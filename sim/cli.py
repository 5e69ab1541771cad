"""`tar-sim`: the simulated drone: a PX4-like MAVLink vehicle, its rendered camera as RTSP, ground truth.

    tar-sim --scenario NAME_OR_PATH [--mavlink URL] [--rtsp-port N] [--truth PATH]
            [--truth-udp HOST:PORT|off] [--duration S] [--no-video] [--fps N]
            [--camera sensor|clean] [--seed N] [--bitrate-kbps N]

The renderer loop runs at --fps on the wall clock: each tick it reads the vehicle's current state, renders
the camera (unless --no-video), pushes the frame to rtsp://127.0.0.1:PORT/live and publishes one truth
record (sim/truth.py). Scenario time t is seconds since start. `--camera sensor` (default) records the
scene as a real camera would (sim/sensor.py: lighting, auto-exposure, motion blur, rolling shutter,
vignetting, shot and read noise); `--camera clean` streams the plain render (sim.camera.Renderer), for
tests that compare images. `--seed` is added to every seed of the scenario (noise, clouds, wind gusts).
H.264 is capped at --bitrate-kbps (x264 CBR, default 2048: a 640x480 link's budget). Exit codes: 0 after
--duration or on SIGINT/SIGTERM, 1 a part failed while starting or running, 2 bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Protocol

import cv2

from sim.camera import DronePose, PinholeCamera, Renderer
from sim.dynamics import WindGusts
from sim.scenario import Scenario, ScenarioError, load_scenario
from sim.sensor import SensorCamera
from sim.template import write_template
from sim.truth import (
    DEFAULT_TRUTH_UDP,
    TruthError,
    TruthPublisher,
    distractor_boxes,
    parse_hostport,
    truth_record,
)
from sim.world import World


class VehicleLike(Protocol):
    """What the loop needs of a vehicle: sim.vehicle.SimVehicle fits."""

    def start(self) -> Any: ...
    def stop(self) -> None: ...
    def state(self) -> Any: ...


class FrameSink(Protocol):
    """What the loop needs of a video output: sim.rtsp.RtspServer fits."""

    def push(self, image: Any, frame: int | None = None) -> bool: ...


class BadInputError(Exception):
    """A command-line value is invalid (exit 2)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tar-sim", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="name in configs/scenarios/ or a YAML path")
    parser.add_argument("--mavlink", default="udpout:127.0.0.1:14540", help="vehicle's MAVLink URL")
    parser.add_argument("--rtsp-port", type=int, default=8554, help="RTSP port (0: a free one)")
    parser.add_argument("--truth", default=None, help="write truth records to this JSONL file")
    parser.add_argument(
        "--template", default=None, metavar="PNG",
        help="first write a picture of the target here (its texture rotated 20 deg, not a frame crop)",
    )  # fmt: skip
    parser.add_argument(
        "--realtime",
        type=int,
        default=5,
        metavar="PRIORITY",
        help="the vehicle's and the video encoder/sender's threads SCHED_RR at this priority where permitted "
        "(root, CAP_SYS_NICE, RLIMIT_RTPRIO), as a drone's autopilot and camera encoder have their own "
        "hardware; the renderer keeps normal priority (0: all normal; default 5, below the GCS's 10)",
    )
    parser.add_argument(
        "--frames-log",
        default=None,
        help="write {frame, sent} JSONL: when each frame left the encoder (UNIX s), to tell a late camera "
        "from a late GCS",
    )
    parser.add_argument(
        "--truth-udp", default="{}:{}".format(*DEFAULT_TRUTH_UDP), help="HOST:PORT for live truth, or off"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    parser.add_argument("--no-video", action="store_true", help="no rendering to RTSP (truth still runs)")
    parser.add_argument("--fps", type=float, default=30.0, help="frame and truth rate, 1..120")
    parser.add_argument(
        "--camera",
        choices=["sensor", "clean"],
        default="sensor",
        help="sensor: a real camera's effects (default); clean: the plain render",
    )
    parser.add_argument("--seed", type=int, default=0, help="added to the scenario's seeds (>= 0)")
    parser.add_argument("--bitrate-kbps", type=int, default=2048, help="H.264 bitrate cap, 100..50000")
    return parser


def pose_from_state(state: Any) -> DronePose:
    """A DronePose from a sim.vehicle_state.VehicleState (position_ned_m, yaw/roll/pitch_deg)."""
    n, e, d = state.position_ned_m
    return DronePose(float(n), float(e), float(d), float(state.yaw_deg), float(state.roll_deg),
                     float(state.pitch_deg))  # fmt: skip


def make_camera(
    scenario: Scenario, world: World, *, camera: str = "sensor", seed: int = 0
) -> Renderer | SensorCamera:
    """The frame source: SensorCamera (a real camera's effects) or the clean Renderer."""
    pinhole = PinholeCamera(scenario.camera)
    if camera == "clean":
        return Renderer(world, pinhole, seed=seed)
    return SensorCamera(world, pinhole, scenario.camera.sensor, scenario.lighting, seed=seed)


def run_loop(
    scenario: Scenario,
    vehicle: VehicleLike,
    truth: TruthPublisher,
    stop: threading.Event,
    *,
    fps: float = 30.0,
    video: FrameSink | None = None,
    duration_s: float | None = None,
    camera: str = "sensor",
    seed: int = 0,
) -> int:
    """Render and publish at `fps` until `stop` is set or `duration_s` passes; returns frames done.

    Late ticks are dropped, not bunched: the loop never runs faster than `fps`. `camera`: "sensor" or
    "clean" (see make_camera); `seed` is added to the scenario's seeds.
    """
    world = World(scenario, grayscale=scenario.camera.grayscale)
    renderer = make_camera(scenario, world, camera=camera, seed=seed)
    period = 1.0 / fps
    t0 = time.monotonic()
    frame, deadline = 0, t0
    while not stop.is_set():
        t = time.monotonic() - t0
        if duration_s is not None and t >= duration_s:
            break
        pose = pose_from_state(vehicle.state())
        if video is not None:
            image, view = renderer.render(pose, t)
            video.push(image, frame)
        else:
            view = renderer.observe(pose, t)
        lens = getattr(renderer, "lens", None)  # the sensor camera's; the clean render has none
        boxes = distractor_boxes(world, renderer.camera, pose, t, lens) if scenario.distractors else []
        truth.publish(truth_record(t, time.time(), frame, pose, view, boxes, _sensor_state(renderer, video)))
        frame += 1
        deadline = max(deadline + period, time.monotonic())
        stop.wait(max(0.0, deadline - time.monotonic()))
    return frame


def wind_model(scenario: Scenario, seed: int = 0) -> WindGusts | None:
    """The scenario's wind on the vehicle (its gusts seeded with wind.seed + seed), None for still air."""
    w = scenario.vehicle.wind
    if w is None:
        return None
    return WindGusts(w.mean_ned_m_s, gust_std_m_s=w.gust_std_m_s, gust_tau_s=w.gust_tau_s, seed=w.seed + seed)


def _sensor_state(renderer: Renderer | SensorCamera, video: FrameSink | None) -> dict[str, float] | None:
    if video is None or not isinstance(renderer, SensorCamera):
        return None
    exposure = renderer.exposure
    return {"exposure_ms": round(exposure.time_s * 1000.0, 2), "gain": round(exposure.gain, 2)}


@contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class _FramesLog:
    """--frames-log: one JSON line per frame sent, {"frame": n, "sent": UNIX s}, flushed per line."""

    def __init__(self, path: str) -> None:
        self._f = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed by __exit__)
        self._lock = threading.Lock()

    def write(self, frame: int, sent_s: float) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.write(json.dumps({"frame": frame, "sent": round(sent_s, 4)}) + "\n")
                self._f.flush()

    def __enter__(self) -> _FramesLog:
        return self

    def __exit__(self, *_: object) -> None:
        with self._lock:
            self._f.close()


def _check(args: argparse.Namespace) -> tuple[Scenario, tuple[str, int] | None]:
    if not 1.0 <= args.fps <= 120.0:
        raise BadInputError(f"--fps {args.fps} is outside 1..120")
    if args.duration is not None and args.duration <= 0:
        raise BadInputError(f"--duration {args.duration} must be positive")
    if not 0 <= args.realtime <= 99:
        raise BadInputError(f"--realtime {args.realtime} is outside 0..99")
    if not 0 <= args.rtsp_port <= 65535:
        raise BadInputError(f"--rtsp-port {args.rtsp_port} is outside 0..65535")
    if args.seed < 0:
        raise BadInputError(f"--seed {args.seed} must be >= 0")
    if not 100 <= args.bitrate_kbps <= 50_000:
        raise BadInputError(f"--bitrate-kbps {args.bitrate_kbps} is outside 100..50000")
    try:
        return load_scenario(args.scenario), parse_hostport(args.truth_udp)
    except (ScenarioError, TruthError) as exc:
        raise BadInputError(str(exc)) from None


def _start_parts(stack: ExitStack, args: argparse.Namespace, scenario: Scenario) -> tuple[Any, Any]:
    from sim.vehicle import SimVehicle

    v = scenario.vehicle
    home = (v.home_lat_deg, v.home_lon_deg, v.home_alt_m)
    wind = wind_model(scenario, args.seed)
    vehicle = SimVehicle(args.mavlink, home=home, params=v.params, wind=wind, realtime=args.realtime)
    vehicle.start()
    stack.callback(vehicle.stop)
    if args.no_video:
        return vehicle, None
    from sim.rtsp import RtspServer

    cam = scenario.camera
    on_sent = stack.enter_context(_FramesLog(args.frames_log)).write if args.frames_log else None
    rtsp = RtspServer(width=cam.width, height=cam.height, fps=args.fps, port=args.rtsp_port, path="/live",
                      bitrate_kbps=args.bitrate_kbps, on_sent=on_sent,
                      realtime=args.realtime)  # fmt: skip
    rtsp.start()
    stack.callback(rtsp.stop)
    return vehicle, rtsp


def _die_with_parent() -> None:
    """With TAR_SIM_DIE_WITH_PARENT=<pid> (server/experiments/sim_process.py), on Linux: SIGTERM to this
    process when that parent ends (PR_SET_PDEATHSIG), and exit now if it has already."""
    parent = os.environ.get("TAR_SIM_DIE_WITH_PARENT")
    if not parent or not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if str(os.getppid()) != parent:
        sys.exit(0)  # the parent ended before the request took effect


def main(argv: list[str] | None = None) -> int:
    _die_with_parent()
    args = build_parser().parse_args(argv)
    try:
        scenario, truth_udp = _check(args)
    except BadInputError as exc:
        print(f"tar-sim: error: {exc}", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)  # the renderer runs on one core, leaving the rest to the GCS
    with ExitStack() as stack, _stop_on_signals() as stop:
        try:
            if args.template:
                write_template(scenario, Path(args.template))
                print(f"template: {args.template}", flush=True)
            truth = stack.enter_context(TruthPublisher(args.truth, truth_udp))
            vehicle, rtsp = _start_parts(stack, args, scenario)
        except Exception as exc:  # our parts' errors carry one clear line
            print(f"tar-sim: error: {exc}", file=sys.stderr)
            return 1
        print(f"tar-sim: scenario {scenario.name}: {scenario.description}", flush=True)
        print(f"mavlink: {args.mavlink}", flush=True)
        print(f"video: {rtsp.url if rtsp is not None else 'off (--no-video)'}", flush=True)
        where = "off" if truth_udp is None else f"udp://{truth_udp[0]}:{truth_udp[1]}"
        cam = scenario.camera  # the lens a GCS needs to set itself up by (server/experiments/sim_process.py)
        print(
            f"lens: hfov_deg={cam.hfov_deg:g} tilt_deg={cam.tilt_deg:g} size={cam.width}x{cam.height}",
            flush=True,
        )
        print(f"truth: {where}" + (f", file {args.truth}" if args.truth else ""), flush=True)
        print(f"camera: {args.camera}, seed {args.seed}, H.264 {args.bitrate_kbps} kbit/s", flush=True)
        frames = run_loop(scenario, vehicle, truth, stop, fps=args.fps, video=rtsp, duration_s=args.duration,
                          camera=args.camera, seed=args.seed)  # fmt: skip
        print(f"tar-sim: stopped after {frames} frames", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
