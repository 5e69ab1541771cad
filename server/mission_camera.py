"""The camera component (server.mavcam) on the Mission: the live frame, the track, and the one place that
turns a query into tracking (Mission.set_target, the same as the web page's)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mav

from mavudp.link import LinkError
from server.mavcam.camera import Ground, MavlinkCamera
from server.mavcam.info import CameraDescription
from server.mavcam.protocol import Reason, Refusal
from server.pipeline.errors import PipelineError, QueryError
from server.pipeline.types import Query, TrackState

if TYPE_CHECKING:
    from server.mission import Mission

TAKE_TIMEOUT_S = 2.0  # the web API's loop answers a query in milliseconds; past this it is stuck


class MissionHost:
    """CameraHost on a Mission whose operator actions run on `loop` (the web server's event loop)."""

    def __init__(self, mission: Mission, loop: asyncio.AbstractEventLoop) -> None:
        self.mission = mission
        self.loop = loop

    def frame_size(self) -> tuple[int, int] | None:
        return self.mission.vision.frame_size

    def stream_fps(self) -> float:
        st = self.mission.vision.stats()
        return float(st.fps) if st else 0.0

    def track(self) -> TrackState | None:
        out = self.mission.latest
        return out.track if out is not None else None

    def take(self, query: Query | None) -> Refusal | None:
        coro = self.mission.set_target(query) if query is not None else self.mission.clear_target()
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            fut.result(TAKE_TIMEOUT_S)
        except QueryError as exc:
            return Refusal(mav.MAV_RESULT_DENIED, Reason.OUT_OF_RANGE, f"query refused: {exc}")
        except PipelineError as exc:
            return Refusal(mav.MAV_RESULT_TEMPORARILY_REJECTED, Reason.NOT_READY, str(exc))
        except concurrent.futures.TimeoutError:
            fut.cancel()
            why = f"the GCS did not take the query in {TAKE_TIMEOUT_S:g} s"
            return Refusal(mav.MAV_RESULT_FAILED, Reason.NOT_READY, why)
        return None

    def ground(self) -> Ground:
        tel = self.mission.vehicle.telemetry()
        p = tel.position_ned
        return (
            self.mission.ground.current(time.monotonic()),
            tel.global_position,
            (p.north_m, p.east_m, p.down_m),
        )

    def describe(self) -> CameraDescription:
        s = self.mission.settings
        return CameraDescription(
            s.qgc.video_uri or s.connection.video_url, s.flight.camera_hfov_deg, geo=True
        )


def start_camera(mission: Mission, loop: asyncio.AbstractEventLoop) -> MavlinkCamera:
    """The camera component of `mission` (settings.qgc), started.

    Raises:
        LinkError: its socket cannot be opened (the message names the URL).
    """
    host = MissionHost(mission, loop)
    q = mission.settings.qgc
    try:
        return MavlinkCamera(q.mavlink_url, q.system_id, host, host.describe).start()
    except LinkError as exc:
        raise LinkError(f"qgc.mavlink_url: {exc}") from None
