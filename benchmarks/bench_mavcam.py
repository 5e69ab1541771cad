"""QGroundControl's click-to-track, timed (issue 14's goals): tar-sim apriltag_sine + `tar-gcs serve` as
processes, the drone hovering at 6 m over the slow tag, and a QGC-like pymavlink client on the ground
station's port. Each try: TRACK_RECTANGLE on the truth box -> CAMERA_TRACKING_IMAGE_STATUS ACTIVE with
IoU >= 0.5 against the truth; STOP -> IDLE; TRACK_POINT on the truth box's centre -> ACTIVE with the box's
centre within 40 px of the truth's; STOP -> IDLE. Then the status stream's rate at 5, 10 and 20 Hz, and the
largest gap between camera heartbeats over the whole run.

    python benchmarks/bench_mavcam.py [--tries 10] [--hog]
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common as mav

from server.mavcam import protocol
from server.pipeline.track import iou
from server.pipeline.types import Box
from tests.mavcam_client import GroundStation, status_box
from tests.sim_process import GcsProcess, SimProcess
from tests.test_server_e2e import SLOW_TARGET, act, status, wait_status
from tests.web.e2e_helpers import CpuHog

ACTIVE, IDLE = mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
TIMEOUT_S = 15.0  # a try that takes longer is counted as a miss


def _centre(b: list[float]) -> tuple[float, float]:
    return (b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0


def _until(gs: GroundStation, pred: Any, t0: float) -> float | None:
    m = gs.pump(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and pred(m), TIMEOUT_S)
    return time.monotonic() - t0 if m is not None else None


def one_try(gcs: GcsProcess, gs: GroundStation, size: tuple[int, int]) -> dict[str, float | None]:
    """Seconds from each command to its status (None: not within TIMEOUT_S)."""
    w, h = size
    out: dict[str, float | None] = {}
    for kind in ("rectangle", "point"):
        s = wait_status(gcs, lambda s: s["truth"]["visible"] and s["track"]["state"] == "idle", 30, "in view")
        x0, y0, x1, y1 = s["truth"]["target_box"]
        t0 = time.monotonic()
        if kind == "rectangle":
            gs.command(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, x0 / w, y0 / h, x1 / w, y1 / h)
        else:
            gs.command(mav.MAV_CMD_CAMERA_TRACK_POINT, (x0 + x1) / 2 / w, (y0 + y1) / 2 / h, 0.02)

        def on_target(m: Any, kind: str = kind) -> bool:
            # the truth (an HTTP call) only for an ACTIVE status: at 20 Hz of statuses, a call for each
            # made this client fall seconds behind the stream on a busy machine (every point try missed)
            box = status_box(m, size)
            if m.tracking_status != ACTIVE or box is None:
                return False
            truth = status(gcs)["truth"]["target_box"]
            if truth is None:
                return False
            if kind == "rectangle":
                return iou(Box(*box), Box(*truth)) >= 0.5
            return math.dist(_centre(box), _centre(truth)) < 40.0

        out[kind] = _until(gs, on_target, t0)
        t0 = time.monotonic()
        gs.command(mav.MAV_CMD_CAMERA_STOP_TRACKING)
        out[f"stop after {kind}"] = _until(gs, lambda m: m.tracking_status == IDLE, t0)
        time.sleep(1.0)  # the models finish the dropped target's work
    return out


def rate(gs: GroundStation, hz: float) -> float:
    gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 1e6 / hz)
    t0 = time.monotonic()
    gs.pump(lambda m: False, 5.0)
    times = gs.status_times(t0 + 0.5)
    return (len(times) - 1) / (times[-1] - times[0])


def _row(name: str, vals: list[float | None]) -> str:
    got = [v for v in vals if v is not None]
    med = f"{statistics.median(got):.2f}" if got else "-"
    worst = f"{max(got):.2f}" if got else "-"
    return f"| {name} | {len(got)}/{len(vals)} | {med} | {worst} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=10)
    ap.add_argument("--hog", action="store_true", help="one busy loop per core beside it")
    ap.add_argument("--log", type=Path, help="write the GCS's output here (TAR_GCS_LOG_LEVEL sets its level)")
    args = ap.parse_args()
    gs = GroundStation()
    with tempfile.TemporaryDirectory() as tmp, SimProcess("apriltag_sine", overrides=SLOW_TARGET) as sim:
        config = sim.gcs_config(Path(tmp), qgc={"enabled": True, "mavlink_url": gs.url})
        with GcsProcess(config, "bench") as gcs:
            gs.discover(15.0)
            size = (wait_status(gcs, lambda s: s["stream"]["width"], 30, "video")["stream"]["width"],
                    status(gcs)["stream"]["height"])  # fmt: skip
            wait_status(gcs, lambda s: s["vehicle"]["health_ok"], 30, "vehicle healthy")
            act(gcs, "arm")
            act(gcs, "takeoff")
            wait_status(gcs, lambda s: s["vehicle"]["relative_alt_m"] > 5.5, 30, "at 6 m")
            wait_status(gcs, lambda s: s["track"]["models_ready"], 90, "models")
            gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 1e6 / 20.0)
            with CpuHog() if args.hog else contextlib.nullcontext():
                tries = [one_try(gcs, gs, size) for _ in range(args.tries)]
                rates = {hz: rate(gs, hz) for hz in (5.0, 10.0, 20.0)}
            if args.log:
                args.log.write_text("\n".join(gcs.output))
    gs.close()
    beats = [t for t, m in gs.seen if m.get_type() == "HEARTBEAT" and m.type == mav.MAV_TYPE_CAMERA]
    gap = max(b - a for a, b in itertools.pairwise(beats))
    print(f"\n{args.tries} tries, {'one busy loop per core beside it' if args.hog else 'quiet'}\n")
    print("| command -> status | on time | median s | worst s |\n|---|---:|---:|---:|")
    for key in tries[0]:
        print(_row(key, [t[key] for t in tries]))
    print("\n| asked Hz | got Hz |\n|---:|---:|")
    for hz, got in rates.items():
        print(f"| {hz:g} | {got:.2f} |")
    print(f"\nlargest heartbeat gap: {gap:.2f} s over {len(beats)} heartbeats")
    return 0


if __name__ == "__main__":
    sys.exit(main())
