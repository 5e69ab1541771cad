"""The MAVLink camera component (server/mavcam) over real loopback UDP, with a fake GCS behind it; the
protocol's pure decoding. The same client against a real tar-sim + tar-gcs serve: test_mavcam_e2e.py."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from server.mavcam import protocol
from server.mavcam.camera import COMPONENT_ID, MavlinkCamera
from server.mavcam.info import CameraDescription, offset_lat_lon
from server.mavcam.protocol import Reason, Refusal
from server.pipeline.types import Box, Click, Query, TrackState, TrackStatus
from tests.mavcam_client import GroundStation, status_box

SIZE = (640, 480)


class FakeHost:
    """A GCS that takes every query and tracks exactly what it was given."""

    def __init__(self, size: tuple[int, int] | None = SIZE) -> None:
        self.size = size
        self.queries: list[Query | None] = []
        self.state: TrackState | None = None

    def frame_size(self) -> tuple[int, int] | None:
        return self.size

    def stream_fps(self) -> float:
        return 30.0

    def track(self) -> TrackState | None:
        return self.state

    def take(self, query: Query | None) -> Refusal | None:
        self.queries.append(query)
        if query is None:
            self.state = TrackState(frame=1, t=0.0, state=TrackStatus.IDLE)
        else:
            box = (
                query
                if isinstance(query, Box)
                else Box(query.x - 10, query.y - 10, query.x + 10, query.y + 10)
            )
            self.state = TrackState(frame=1, t=0.0, state=TrackStatus.TRACKING, box=box, score=0.9)
        return None


@pytest.fixture
def rig() -> Iterator[tuple[GroundStation, MavlinkCamera, FakeHost]]:
    gs, host = GroundStation(), FakeHost()
    cam = MavlinkCamera(
        gs.url, 7, host, lambda: CameraDescription("rtsp://127.0.0.1:8554/live", 70.0)
    ).start()
    try:
        assert gs.discover() == (7, COMPONENT_ID)
        yield gs, cam, host
    finally:
        cam.stop()
        gs.close()


def test_the_camera_describes_itself_on_request(rig: tuple[GroundStation, MavlinkCamera, FakeHost]) -> None:
    gs, _, _ = rig
    ack, ci = gs.request(protocol.MSG_CAMERA_INFORMATION)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert ci is not None
    want = mav.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT | mav.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    assert ci.flags & want == want
    assert ci.flags & mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
    assert (ci.resolution_h, ci.resolution_v) == SIZE
    ack, vs = gs.request(protocol.MSG_VIDEO_STREAM_INFORMATION, protocol.STREAM_ID)
    assert vs is not None
    assert vs.uri == "rtsp://127.0.0.1:8554/live"
    assert vs.framerate == 30.0
    assert vs.hfov == 70
    ack, settings = gs.request(protocol.MSG_CAMERA_SETTINGS)
    assert settings is not None
    assert settings.mode_id == mav.CAMERA_MODE_VIDEO
    legacy = gs.command(mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1)
    assert legacy.result == mav.MAV_RESULT_ACCEPTED
    assert gs.pump(lambda m: m.get_type() == "CAMERA_INFORMATION", 2.0) is not None


def test_a_rectangle_is_a_box_query_and_comes_back_in_the_status_stream(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost],
) -> None:
    gs, _, host = rig
    ack = gs.command(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.25, 0.5, 0.5, 0.75)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    assert host.queries == [Box(160.0, 240.0, 320.0, 360.0)]
    assert gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 50_000).result == 0
    st = gs.pump(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", 1.0)
    assert st is not None
    assert st.tracking_status == mav.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert st.tracking_mode == mav.CAMERA_TRACKING_MODE_RECTANGLE
    assert status_box(st, SIZE) == pytest.approx([160.0, 240.0, 320.0, 360.0], abs=0.01)


def test_a_point_is_a_click_and_stop_clears_it(rig: tuple[GroundStation, MavlinkCamera, FakeHost]) -> None:
    gs, _, host = rig
    assert gs.command(mav.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.25, 0.05).result == mav.MAV_RESULT_ACCEPTED
    assert host.queries == [Click(320.0, 120.0)]
    assert gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 0).result == 0
    st = gs.pump(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", 1.0)
    assert st is not None
    assert st.tracking_mode == mav.CAMERA_TRACKING_MODE_POINT
    assert (st.point_x, st.point_y) == pytest.approx((0.5, 0.25), abs=1e-4)
    assert gs.command(mav.MAV_CMD_CAMERA_STOP_TRACKING).result == mav.MAV_RESULT_ACCEPTED
    assert host.queries[-1] is None
    idle = gs.pump(lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS" and m.tracking_status == 0, 1.0)
    assert idle is not None
    assert math.isnan(idle.rec_top_x)


def test_the_status_stream_keeps_the_asked_rate_and_stops(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost],
) -> None:
    gs, _, _ = rig
    for hz in (5.0, 20.0):
        assert gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 1e6 / hz).result == 0
        t0 = time.monotonic()
        gs.pump(lambda m: False, 2.0)
        times = gs.status_times(t0 + 0.2)  # after the change has taken
        assert (len(times) - 1) / (times[-1] - times[0]) == pytest.approx(hz, rel=0.1)
    assert gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, -1).result == 0
    t0 = time.monotonic()
    gs.pump(lambda m: False, 0.6)
    assert gs.status_times(t0 + 0.1) == []
    beats = [t for t, m in gs.seen if m.get_type() == "HEARTBEAT" and t >= t0 - 3.0]
    assert len(beats) >= 3  # the heartbeat never stopped (1 Hz over the last ~4.6 s)


D, UNKNOWN = mav.MAV_RESULT_DENIED, Reason.UNKNOWN_MESSAGE
NAN, STATUS, ATTITUDE = float("nan"), protocol.MSG_IMAGE_STATUS, mav.MAVLINK_MSG_ID_ATTITUDE
RECT, POINT, INTERVAL = (
    mav.MAV_CMD_CAMERA_TRACK_RECTANGLE,
    mav.MAV_CMD_CAMERA_TRACK_POINT,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
)


@pytest.mark.parametrize(
    ("cmd", "params", "result", "reason"),
    [
        (RECT, (NAN, 0.1, 0.5, 0.5), D, Reason.NOT_FINITE),
        (RECT, (0.1, 0.1, 1.5, 0.5), D, Reason.OUT_OF_RANGE),
        (RECT, (0.3, 0.3, 0.3, 0.6), D, Reason.OUT_OF_RANGE),
        (POINT, (-0.1, 0.5, 0.0), D, Reason.OUT_OF_RANGE),
        (POINT, (0.5, float("inf"), 0.0), D, Reason.NOT_FINITE),
        (INTERVAL, (STATUS, 1000.0), D, Reason.OUT_OF_RANGE),
        (INTERVAL, (ATTITUDE, 1e5), D, UNKNOWN),
        (mav.MAV_CMD_REQUEST_MESSAGE, (ATTITUDE,), D, UNKNOWN),
        (4242, (), mav.MAV_RESULT_UNSUPPORTED, Reason.UNSUPPORTED),
    ],
)
def test_a_bad_command_is_refused_with_a_reason_and_nothing_changes(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost], cmd: int, params: tuple[float, ...], result: int,
    reason: Reason,
) -> None:  # fmt: skip
    gs, cam, host = rig
    ack = gs.command(cmd, *params)
    assert (ack.result, ack.result_param2) == (result, int(reason))
    said = gs.pump(lambda m: m.get_type() == "STATUSTEXT", 0.5)
    if reason in (Reason.UNKNOWN_MESSAGE, Reason.UNSUPPORTED):  # a ground station's probing: the ACK only
        assert said is None
    else:
        assert said is not None  # the reason in words, for the operator
    assert host.queries == []
    assert cam.intervals() == {}


def test_commands_for_another_component_are_not_answered(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost],
) -> None:
    gs, _, host = rig
    gs.link.send(
        mav.MAVLink_command_long_message(7, 1, mav.MAV_CMD_CAMERA_TRACK_POINT, 0, 0.5, 0.5, 0, 0, 0, 0, 0)
    )
    assert gs.pump(lambda m: m.get_type() == "COMMAND_ACK", 0.5) is None
    assert host.queries == []


def test_before_the_first_frame_a_point_is_temporarily_rejected() -> None:
    action = protocol.decode(mav.MAV_CMD_CAMERA_TRACK_POINT, [0.5, 0.5, 0.0, 0, 0, 0, 0], None)
    assert isinstance(action, Refusal)
    assert action.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert action.reason is Reason.NO_VIDEO


def test_a_rectangle_dragged_backwards_is_the_same_box() -> None:
    action = protocol.decode(mav.MAV_CMD_CAMERA_TRACK_RECTANGLE, [0.5, 0.75, 0.25, 0.5, 0, 0, 0], SIZE)
    assert isinstance(action, protocol.Track)
    assert action.query == Box(160.0, 240.0, 320.0, 360.0)


def test_the_geo_status_is_refused_by_a_camera_without_ground_estimates() -> None:
    params = [protocol.MSG_GEO_STATUS, 1e5, 0, 0, 0, 0, 0]
    refused = protocol.decode(mav.MAV_CMD_SET_MESSAGE_INTERVAL, params, SIZE)
    assert isinstance(refused, Refusal)
    assert (refused.result, refused.reason) == (mav.MAV_RESULT_DENIED, Reason.UNKNOWN_MESSAGE)
    got = protocol.decode(mav.MAV_CMD_SET_MESSAGE_INTERVAL, params, SIZE, geo=True)
    assert got == protocol.SetInterval(protocol.MSG_GEO_STATUS, pytest.approx(0.1))
    image = [protocol.MSG_IMAGE_STATUS, 1e5, 0, 0, 0, 0, 0]  # the image status is streamed by every camera
    assert protocol.decode(mav.MAV_CMD_SET_MESSAGE_INTERVAL, image, SIZE) == protocol.SetInterval(
        protocol.MSG_IMAGE_STATUS, pytest.approx(0.1)
    )


def test_lost_and_redetecting_are_errors_and_a_query_without_a_box_is_idle() -> None:
    box = Box(10, 10, 50, 50)
    for state, want in [(TrackStatus.LOST, 2), (TrackStatus.REDETECTING, 2), (TrackStatus.TRACKING, 1)]:
        assert protocol.tracking_status(TrackState(0, 0.0, state, box=box)) == want
    assert protocol.tracking_status(TrackState(0, 0.0, TrackStatus.ACQUIRING)) == 0
    msg = protocol.image_status(TrackState(0, 0.0, TrackStatus.LOST, box=box), 2, SIZE)
    assert np.isnan([msg.rec_top_x, msg.point_x]).all()


def test_a_ground_offset_moves_latitude_and_longitude_by_metres() -> None:
    lat, lon = offset_lat_lon(47.0, 8.0, 111.0, 0.0)
    assert lat - 47.0 == pytest.approx(111.0 / 111_319.5, rel=1e-3)
    assert lon == 8.0
    lat, lon = offset_lat_lon(60.0, 8.0, 0.0, 100.0)
    assert (lon - 8.0) * 111_319.5 * 0.5 == pytest.approx(100.0, rel=1e-3)


def test_a_failing_gcs_never_stops_the_heartbeat_or_the_answers() -> None:
    def broken() -> TrackState:
        raise RuntimeError("the GCS broke")

    gs, host = GroundStation(), FakeHost()
    host.track = broken  # type: ignore[method-assign]
    host.take = lambda q: broken()  # type: ignore[assignment, method-assign]
    cam = MavlinkCamera(gs.url, 7, host, lambda: CameraDescription("rtsp://x", 70.0)).start()
    try:
        gs.discover()
        assert gs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, protocol.MSG_IMAGE_STATUS, 1e5).result == 0
        ack = gs.command(mav.MAV_CMD_CAMERA_TRACK_POINT, 0.5, 0.5, 0.0)
        assert (ack.result, ack.result_param2) == (mav.MAV_RESULT_FAILED, int(Reason.INTERNAL))
        t0 = time.monotonic()
        gs.pump(lambda m: False, 2.5)
        assert len([t for t, m in gs.seen if m.get_type() == "HEARTBEAT" and t > t0]) >= 2
        assert gs.command(mav.MAV_CMD_REQUEST_MESSAGE, protocol.MSG_CAMERA_SETTINGS).result == 0
    finally:
        cam.stop()
        gs.close()


def test_a_broadcast_command_for_another_component_is_left_to_it(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost],
) -> None:
    gs, _, _ = rig
    gs.link.send(mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 5.0))
    assert gs.pump(lambda m: m.get_type() == "COMMAND_ACK", 0.5) is None
    gs.link.send(
        mav.MAVLink_command_long_message(0, 0, mav.MAV_CMD_CAMERA_STOP_TRACKING, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    assert gs.pump(lambda m: m.get_type() == "COMMAND_ACK", 1.0) is not None  # ours: answered


def test_a_long_refusal_is_said_in_chunks_of_one_id(
    rig: tuple[GroundStation, MavlinkCamera, FakeHost],
) -> None:
    _, cam, _ = rig
    sent: list = []
    cam.link.send = sent.append  # type: ignore[method-assign]
    cam._say("x" * 100)
    assert [(m.id, m.chunk_seq, len(m.text)) for m in sent] == [(1, 0, 50), (1, 1, 50), (1, 2, 0)]
    sent.clear()
    cam._say("short")
    assert [(m.id, m.chunk_seq) for m in sent] == [(0, 0)]
