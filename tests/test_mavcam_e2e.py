"""QGroundControl's click-to-track against a real `tar-gcs serve` and a real `tar-sim` (issue 14): a pymavlink
client that behaves like QGC listens on the ground station's port, discovers the camera by its heartbeat,
asks for its information, tracks a rectangle and a point on the simulated target, reads the rectangle back
at the rate it asked for, stops, and sends bad commands that must change nothing.

The tests run in file order and share one flight (the target is in view only from the air).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav

from server.mavcam import protocol
from server.mavcam.info import offset_lat_lon
from server.pipeline.track import iou
from server.pipeline.types import Box
from sim.vehicle import DEFAULT_HOME
from tests.mavcam_client import GroundStation, status_box
from tests.sim_process import GcsProcess, SimProcess
from tests.test_server_e2e import SLOW_TARGET, act, status, wait_status

pytestmark = pytest.mark.slow
TOKEN = "mavcam-token"
STATUS_HZ = 10.0


@pytest.fixture(scope="module")
def station() -> Iterator[GroundStation]:
    gs = GroundStation()
    yield gs
    gs.close()


@pytest.fixture(scope="module")
def sim() -> Iterator[SimProcess]:
    with SimProcess("apriltag_sine", overrides=SLOW_TARGET) as s:
        yield s


@pytest.fixture(scope="module")
def gcs(
    sim: SimProcess, station: GroundStation, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[GcsProcess]:
    config = sim.gcs_config(tmp_path_factory.mktemp("gcs"), qgc={"enabled": True, "mavlink_url": station.url})
    with GcsProcess(config, TOKEN) as g:
        yield g


def _size(g: GcsProcess) -> tuple[int, int]:
    s = wait_status(g, lambda s: s["stream"]["width"], 30, "video")["stream"]
    return s["width"], s["height"]


def _statuses(gs: GroundStation, pred: Any, timeout_s: float) -> Any | None:
    return gs.pump(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and pred(m), timeout_s)


def test_a_ground_station_discovers_the_camera_and_its_video(
    gcs: GcsProcess, sim: SimProcess, station: GroundStation
) -> None:
    assert station.discover(15.0) == (1, mav.MAV_COMP_ID_CAMERA)
    size = _size(gcs)
    ack, ci = station.request(protocol.MSG_CAMERA_INFORMATION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert ci is not None
    assert ci.flags & mav.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    assert ci.flags & mav.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
    assert ci.flags & mav.CAMERA_CAP_FLAGS_HAS_TRACKING_GEO_STATUS
    assert (ci.resolution_h, ci.resolution_v) == size
    _, vs = station.request(protocol.MSG_VIDEO_STREAM_INFORMATION, 0)
    assert vs is not None
    assert vs.uri == sim.rtsp_url
    assert (vs.resolution_h, vs.resolution_v) == size


def test_a_rectangle_on_the_target_is_tracked_and_reported(gcs: GcsProcess, station: GroundStation) -> None:
    wait_status(gcs, lambda s: s["vehicle"]["health_ok"], 20, "vehicle healthy")
    assert act(gcs, "arm").status_code == 200
    assert act(gcs, "takeoff").status_code == 200
    wait_status(gcs, lambda s: s["vehicle"]["relative_alt_m"] > 5.5, 20, "at 6 m")
    s = wait_status(gcs, lambda s: s["track"]["models_ready"] and s["truth"]["visible"], 60, "models, target")
    w, h = size = _size(gcs)
    assert (
        station.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 1e6 / STATUS_HZ).result
        == 0
    )
    x0, y0, x1, y1 = s["truth"]["target_box"]
    t0 = time.monotonic()
    ack = station.command(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, x0 / w, y0 / h, x1 / w, y1 / h)
    assert ack.result == mav.MAV_RESULT_ACCEPTED

    def on_truth(m: Any) -> bool:
        box, truth = status_box(m, size), status(gcs)["truth"]["target_box"]
        if m.tracking_status != mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE or box is None or truth is None:
            return False
        return iou(Box(*box), Box(*truth)) >= 0.5

    active = _statuses(station, on_truth, 5.0)  # the goal's 2 s is bench_mavcam.py's to measure
    assert active is not None, f"no ACTIVE status on the target within 5 s: {status(gcs)['track']}"
    assert active.tracking_mode == mav.CAMERA_TRACKING_MODE_RECTANGLE
    print(f"rectangle -> ACTIVE on the target in {time.monotonic() - t0:.2f} s")
    t1 = time.monotonic()
    station.pump(lambda m: False, 3.0)
    times = station.status_times(t1)
    rate = (len(times) - 1) / (times[-1] - times[0])
    print(f"status stream {rate:.2f} Hz (asked {STATUS_HZ:g})")
    assert rate == pytest.approx(STATUS_HZ, rel=0.1)


def test_the_target_is_placed_on_the_ground_in_status_and_geo_status(
    gcs: GcsProcess, station: GroundStation
) -> None:
    s = wait_status(gcs, lambda s: s["target_ground"] is not None, 10, "a ground estimate")
    assert s["target_ground"]["error_m"] < 0.5  # the error's figure is the eval's to measure; here: it works
    interval = station.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_GEO_STATUS, 1e6 / 5.0)
    assert interval.result == mav.MAV_RESULT_ACCEPTED
    active = mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    geo = station.pump(
        lambda m: m.get_type() == "CAMERA_TRACKING_GEO_STATUS" and m.tracking_status == active, 3.0
    )
    assert geo is not None, f"no ACTIVE geo status: {status(gcs)['target_ground']}"
    truth = status(gcs)["truth"]["target"]
    lat, lon = offset_lat_lon(DEFAULT_HOME[0], DEFAULT_HOME[1], truth[0], truth[1])
    metres = (
        (geo.lat * 1e-7 - lat) * 111_320.0,
        (geo.lon * 1e-7 - lon) * 111_320.0 * math.cos(math.radians(lat)),
    )
    assert math.hypot(*metres) < 0.5
    assert station.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_GEO_STATUS, -1).result == 0


def test_bad_commands_are_refused_and_the_track_goes_on(gcs: GcsProcess, station: GroundStation) -> None:
    before = status(gcs)["track"]
    assert before["state"] == "tracking"
    nan = float("nan")
    for cmd, params in [
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (nan, 0.2, 0.4, 0.4)),
        (mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, (0.2, 0.2, 1.2, 0.4)),
        (mav.MAV_CMD_CAMERA_TRACK_POINT, (0.5, -3.0, 0.0)),
        (31999, (1.0, 2.0)),
    ]:
        ack = station.command(cmd, *params)
        assert ack.result in (mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED)
        assert ack.result_param2 != 0
    after = status(gcs)
    assert after["track"]["state"] == "tracking"
    assert after["track"]["redetections"] == before["redetections"]
    assert not any("new box query" in e["message"] for e in after["events"] if e["t"] > time.time() - 2.0)


def test_stop_is_idle_at_once(gcs: GcsProcess, station: GroundStation) -> None:
    t0 = time.monotonic()
    assert station.command(mav.MAV_CMD_CAMERA_STOP_TRACKING).result == mav.MAV_RESULT_ACCEPTED
    idle = _statuses(station, lambda m: m.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_IDLE, 2.0)
    assert idle is not None, f"not IDLE within 2 s of stop: {status(gcs)['track']}"
    print(f"stop -> IDLE in {time.monotonic() - t0:.2f} s")
    assert status(gcs)["track"]["state"] == "idle"


def test_a_point_on_the_target_is_tracked(gcs: GcsProcess, station: GroundStation) -> None:
    s = wait_status(gcs, lambda s: s["truth"]["visible"], 30, "target in view")
    w, h = size = _size(gcs)
    x0, y0, x1, y1 = s["truth"]["target_box"]
    t0 = time.monotonic()
    ack = station.command(mav.MAV_CMD_CAMERA_TRACK_POINT, (x0 + x1) / 2 / w, (y0 + y1) / 2 / h, 0.02)
    assert ack.result == mav.MAV_RESULT_ACCEPTED

    def active(m: Any) -> bool:
        box = status_box(m, size)
        truth = status(gcs)["truth"]["target_box"]
        centre = lambda b: ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0)  # noqa: E731
        if m.tracking_status != mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE or box is None:
            return False
        return math.dist(centre(box), centre(truth)) < 40.0

    got = _statuses(station, active, 20.0)  # a click waits for the models (bench_mavcam.py times it)
    assert got is not None, f"no ACTIVE status on the target within 20 s of a point: {status(gcs)['track']}"
    assert got.tracking_mode == mav.CAMERA_TRACKING_MODE_POINT
    print(f"point -> ACTIVE on the target in {time.monotonic() - t0:.2f} s")


def test_the_heartbeat_never_stopped(station: GroundStation) -> None:
    beats = [t for t, m in station.seen if m.get_type() == "HEARTBEAT" and m.type == mav.MAV_TYPE_CAMERA]
    assert len(beats) >= 5
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    assert max(gaps) < 1.5, f"a heartbeat gap of {max(gaps):.2f} s"
