"""The target's ground estimate in the GCS (server/target_ground.py), its eval figure
(server/evaluation/ground.py) and its MAVLink geo status (server/mavcam/info.py)."""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from server.evaluation.ground import ground_error
from server.evaluation.records import STREAMS, load_run
from server.flight.ground_target import GroundEstimate, project_ground
from server.flight.types import PositionNed, Telemetry
from server.mavcam.info import geo_status, offset_lat_lon
from server.pipeline.types import Box, Frame, TrackState, TrackStatus
from server.settings import FlightSettings
from server.target_ground import FRESH_S, TargetGround, track_columns
from server.vision_loop import VisionOutput

SIZE = (640, 480)
HOME = (47.397742, 8.545594, 488.0)


IMAGE = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)


def _frame(t: float) -> Frame:
    return Frame(image=IMAGE, index=round(t * 30), t=t, received_monotonic=t)


def _out(t: float, target: tuple[float, float], state: TrackStatus = TrackStatus.TRACKING) -> VisionOutput:
    """A processed frame whose 20 px box is centred on the image of a ground point seen from 5 m."""
    px = project_ground(*target, SIZE, 70.0, -90.0, 0.0, 0.0, 0.0, (0.0, 0.0, -5.0))
    assert px is not None
    box = Box(px[0] - 10, px[1] - 10, px[0] + 10, px[1] + 10)
    return VisionOutput(_frame(t), TrackState(frame=0, t=t, state=state, box=box, score=0.9), t, None)


TEL = Telemetry(connected=True, position_ned=PositionNed(0.0, 0.0, -5.0))


def test_a_target_moving_under_the_drone_is_placed_and_followed_on_the_ground() -> None:
    g = TargetGround(FlightSettings())
    for k in range(90):  # 3 s at 30 fps, 0.5 m/s north
        t = k / 30.0
        est = g.update(_out(t, (0.5 * t - 0.75, 0.4)), TEL)
        assert est is not None
    assert (est.north_m, est.east_m) == pytest.approx((0.5 * t - 0.75, 0.4), abs=0.02)
    assert est.vn_mps == pytest.approx(0.5, abs=0.05)
    now = time.monotonic()
    status = g.status(now, (0.5 * t - 0.75, 0.4))
    assert status is not None
    assert status["error_m"] < 0.02
    assert g.status(now + FRESH_S + 0.1, None) is None  # stale: no box since
    g.reset()  # a new query
    assert g.current(time.monotonic()) is None
    assert g.tracker.latest is None


def test_a_position_that_is_not_a_number_never_poisons_the_estimate() -> None:
    g = TargetGround(FlightSettings())
    assert g.update(_out(0.0, (0.0, 0.0)), TEL) is not None
    bad = Telemetry(connected=True, position_ned=PositionNed(float("nan"), 0.0, -5.0))
    assert g.update(_out(0.1, (0.1, 0.0)), bad) is None
    est = g.update(_out(0.2, (0.2, 0.0)), TEL)
    assert est is not None
    assert math.isfinite(est.north_m)
    assert est.north_m == pytest.approx(0.2, abs=0.05)


def test_only_tracked_frames_measure_and_idle_forgets() -> None:
    g = TargetGround(FlightSettings())
    assert g.update(_out(0.0, (0.0, 0.0)), TEL) is not None
    assert g.update(_out(0.1, (1.0, 0.0), TrackStatus.REDETECTING), TEL) is None
    assert g.tracker.latest is not None
    assert g.tracker.latest.north_m == pytest.approx(0.0, abs=1e-6)
    assert g.update(_out(0.2, (1.0, 0.0)), Telemetry(connected=False)) is None  # no vehicle: no attitude
    assert g.update(_out(0.3, (0.0, 0.0), TrackStatus.IDLE), TEL) is None
    assert g.tracker.latest is None
    assert track_columns(None) == dict.fromkeys(("gn", "ge", "gvn", "gve", "g_sigma"))


def _write(folder: Path, stream: str, rows: list[dict[str, float | str]]) -> None:
    with open(folder / f"{stream}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=STREAMS[stream], extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def test_the_eval_scores_each_estimate_against_the_truth_of_its_frame(tmp_path: Path) -> None:
    (tmp_path / "meta.json").write_text("{}")
    (tmp_path / "events.jsonl").write_text("")
    truth = [{"t": 10.0 + k * 0.1, "target_n": k * 0.1, "target_e": 0.0} for k in range(20)]
    # each estimate 0.2 m east of the truth rendered at or before it; one row without an estimate
    track = [{"t": 10.05 + k * 0.1, "state": "tracking", "gn": k * 0.1, "ge": 0.2} for k in range(19)]
    track.append({"t": 12.0, "state": "lost", "gn": "", "ge": ""})
    _write(tmp_path, "truth", truth)
    _write(tmp_path, "track", track)
    got = ground_error(load_run(tmp_path))
    assert got["ground_samples"] == 19
    assert got["ground_error_mean_m"] == pytest.approx(0.2, abs=1e-6)
    assert got["ground_error_p95_m"] == pytest.approx(0.2, abs=1e-6)


def test_the_geo_status_places_the_estimate_from_the_vehicles_own_position() -> None:
    est = GroundEstimate(
        t=0.0, north_m=3.0, east_m=-4.0, vn_mps=0.0, ve_mps=0.5, sigma_m=0.05, sigma_v_mps=0.05
    )
    active = mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    # the vehicle 1 m north of the local origin at 5 m: the target lies 2 m north and 4 m west of it
    drone = (HOME[0], HOME[1], HOME[2] + 5.0)
    msg = geo_status(active, est, drone, (1.0, 0.0, -5.0))
    lat, lon = offset_lat_lon(HOME[0], HOME[1], 2.0, -4.0)
    assert (msg.lat, msg.lon) == (round(lat * 1e7), round(lon * 1e7))
    assert msg.alt == pytest.approx(HOME[2])  # the ground below the vehicle, at the origin's level
    assert msg.dist == pytest.approx(math.sqrt(4 + 16 + 25))
    assert msg.hdg == pytest.approx(math.pi / 2)  # moving east
    assert msg.hdg_acc == pytest.approx(math.atan2(0.05, 0.5))
    standing = GroundEstimate(
        t=0.0, north_m=3.0, east_m=-4.0, vn_mps=0.02, ve_mps=0.0, sigma_m=0.05, sigma_v_mps=0.05
    )
    assert math.isnan(geo_status(active, standing, drone, (1.0, 0.0, -5.0)).hdg)  # its speed is noise
    assert msg.h_acc == pytest.approx(0.05)
    # tracked but not placed (no global position yet): an error, no position
    no_fix = geo_status(active, est, None, (0.0, 0.0, -5.0))
    assert no_fix.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_ERROR
    idle = geo_status(mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE, None, drone, (0.0, 0.0, -5.0))
    assert idle.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE
    assert math.isnan(idle.vel_n)
    far = GroundEstimate(t=0.0, north_m=1e9, east_m=0.0, vn_mps=0.0, ve_mps=0.0, sigma_m=1.0)
    assert geo_status(active, far, drone, (0.0, 0.0, -5.0)).tracking_status == 2  # no latitude there
    msg.pack(mav.MAVLink(None))  # every field fits its wire type
