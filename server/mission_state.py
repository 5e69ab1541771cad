"""The mission's state snapshot and its run bookkeeping (what a run records and how it is summarised)."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from server.evaluation.records import RunRecorder, distractor_cell
from server.flight.offboard import FlightEvent, SessionState
from server.flight.types import Telemetry
from server.pipeline.types import TrackStatus
from server.target_ground import track_columns
from server.trajectory_buffer import TrajectoryBuffer

if TYPE_CHECKING:
    from server.flight.ground_target import GroundEstimate
    from server.mission import Mission
    from server.vision_loop import VisionOutput

log = logging.getLogger(__name__)

DtwFn = Callable[..., dict[str, float] | None]
# The live score covers the last LIVE_WINDOW_S of the run (exact DTW of that window): its cost per update is
# bounded however long the flight (the whole run's exact DTW grows linearly with it, and ran every 2 s).
# Two minutes hold several of the scenarios' target laps; the whole run is scored exactly when it ends.
LIVE_WINDOW_S = 120.0


def truth_row(rec: dict[str, Any], t: float) -> dict[str, Any]:
    """Flatten a truth record (nested JSON of the simulator / mocap bridge) into a truth.csv row."""
    d, g = rec.get("drone", {}), rec.get("target", {})
    box = rec.get("target_box") or [None] * 4
    return {
        "t": t,
        "frame": rec.get("frame"),
        "drone_n": d.get("n"), "drone_e": d.get("e"), "drone_d": d.get("d"),
        "drone_yaw_deg": d.get("yaw_deg"),
        "target_n": g.get("n"), "target_e": g.get("e"), "target_d": g.get("d"),
        "visible": int(bool(rec.get("visible"))),
        "box_x0": box[0], "box_y0": box[1], "box_x1": box[2], "box_y1": box[3],
        "distractors": distractor_cell(rec.get("distractors")),
    }  # fmt: skip


class RunTracker:
    """The current run's recorder plus what its summary needs. Thread-safe (vision thread + loop)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.recorder: RunRecorder | None = None
        self.finishing: str | None = None  # the id of a detached run whose summary is being written
        self.dtw: dict[str, float] | None = None
        self._reset()

    def _reset(self) -> None:
        self._t0 = time.time()
        self._truth = TrajectoryBuffer()  # bounded: decimates instead of growing (server/trajectory_buffer)
        self._frames = 0
        self._tracked = 0
        self._redetections0: int | None = None
        self._redetections = 0
        self._lost_since: float | None = None
        self._reacquire: list[float] = []
        self._prev_state: TrackStatus | None = None
        self._ious: list[float] = []

    def open(self, recorder: RunRecorder) -> None:
        with self._lock:
            self._reset()
            self.recorder = recorder
            self.dtw = None

    def event(self, kind: str, message: str) -> None:
        rec = self.recorder
        if rec is not None:
            rec.event(kind, message=message)

    def record_track(
        self, out: VisionOutput, on_event: Callable[[str, str], None], ground: GroundEstimate | None = None
    ) -> None:
        """One processed frame: track.csv row (with the target's ground estimate when this frame updated
        it), loss / re-detection events, tracked fraction."""
        tr = out.track
        if tr is None:
            return
        prev, self._prev_state = self._prev_state, tr.state
        if prev is not None and prev != tr.state:
            if tr.state in (TrackStatus.LOST, TrackStatus.REDETECTING) and prev is TrackStatus.TRACKING:
                on_event("loss", f"target lost at frame {tr.frame}")
            elif tr.state is TrackStatus.TRACKING and prev in (TrackStatus.LOST, TrackStatus.REDETECTING):
                on_event("redetection", f"target re-acquired at frame {tr.frame}")
        rec = self.recorder
        if rec is None:
            return
        with self._lock:
            self._frames += 1
            self._tracked += tr.state is TrackStatus.TRACKING
            if self._redetections0 is None:
                self._redetections0 = tr.redetections
            self._redetections = tr.redetections - self._redetections0
            if tr.state is TrackStatus.TRACKING and self._lost_since is not None:
                self._reacquire.append(out.wall_time - self._lost_since)
                self._lost_since = None
            elif tr.state in (TrackStatus.LOST, TrackStatus.REDETECTING) and self._lost_since is None:
                self._lost_since = out.wall_time
        b = tr.box.as_list() if tr.box else [None] * 4
        rec.record(
            "track",
            {"t": out.wall_time, "frame": tr.frame, "state": tr.state.value, "score": tr.score,
             "x0": b[0], "y0": b[1], "x1": b[2], "y1": b[3], "track_ms": tr.latency_ms.get("track"),
             **track_columns(ground)},
        )  # fmt: skip

    def record_truth(self, rec: dict[str, Any]) -> None:
        recorder = self.recorder
        if recorder is None:
            return
        t = float(rec.get("stamp") or time.time())
        row = truth_row(rec, t)
        recorder.record("truth", row)
        vals = (t, row["drone_n"], row["drone_e"], row["drone_d"], row["target_n"], row["target_e"],
                row["target_d"])  # fmt: skip
        if all(isinstance(v, int | float) and math.isfinite(v) for v in vals):
            with self._lock:
                self._truth.append(vals)

    def record_telemetry(self, tel: Telemetry) -> None:
        rec = self.recorder
        if rec is None:
            return
        p, v = tel.position_ned, tel.velocity_ned_m_s
        rec.record(
            "telemetry",
            {"t": time.time(), "n": p.north_m, "e": p.east_m, "d": p.down_m,
             "vn": v[0], "ve": v[1], "vd": v[2], "yaw_deg": tel.yaw_deg, "armed": int(tel.armed),
             "in_air": int(tel.in_air),
             "flight_mode": tel.flight_mode, "battery_pct": tel.battery_pct},
        )  # fmt: skip

    def record_flight_event(self, ev: FlightEvent) -> None:
        rec = self.recorder
        if rec is None:
            return
        if ev.kind == "setpoint" and ev.command is not None:
            c = ev.command
            rec.record(
                "commands",
                {"t": time.time(), "forward_m_s": c.forward_m_s, "right_m_s": c.right_m_s,
                 "down_m_s": c.down_m_s, "yawspeed_deg_s": c.yawspeed_deg_s, "reason": ev.message},
            )  # fmt: skip
        else:
            rec.event(ev.kind, message=ev.message)

    def live_dtw(self, dtw_fn: DtwFn, window_s: float = LIVE_WINDOW_S) -> dict[str, float] | None:
        """Mean DTW of the run's last `window_s` seconds from the truth stream (None without truth)."""
        with self._lock:
            arr = self._truth.recent(window_s)
        score = _score(arr, dtw_fn)
        return None if score is None else {**score, "window_s": window_s}

    def close(self, reason: str, dtw_fn: DtwFn) -> dict[str, Any] | None:
        """End the run and write summary.json (`detach` then its `finish`, on this thread)."""
        finish = self.detach(reason)
        return None if finish is None else finish(dtw_fn)

    def detach(self, reason: str) -> Callable[[DtwFn], dict[str, Any]] | None:
        """End the run now (cheap): nothing more is recorded into it. None when no run is open.

        Returns:
            finish(dtw_fn): scores the whole run (exact DTW over every buffered sample: seconds for an hour)
            and writes summary.json; run it on any thread. `finishing` holds the run's id until it is done.
        """
        with self._lock:
            rec, self.recorder = self.recorder, None
            if rec is None:
                return None
            self.finishing = rec.folder.name
            truth = self._truth.all()
            summary: dict[str, Any] = {
                "reason": reason,
                "duration_s": time.time() - self._t0,
                "tracked_fraction": self._tracked / self._frames if self._frames else None,
                "frames": self._frames,
                "redetections": self._redetections,
                "unrecovered_losses": int(self._lost_since is not None),
                "reacquire_s": [round(x, 3) for x in self._reacquire],
            }

        def finish(dtw_fn: DtwFn) -> dict[str, Any]:
            try:
                score = _score(truth, dtw_fn)
                summary["mean_dtw_m"] = score["mean_m"] if score else None
                summary["dtw_distance_m"] = score["distance_m"] if score else None
                rec.close(summary)
            finally:
                self.finishing = None
            return summary

        return finish


def _score(arr: np.ndarray, dtw_fn: DtwFn) -> dict[str, float] | None:
    """dtw_fn over (n, 7) truth rows (t, drone NED, target NED); None for < 2 rows or a refusal."""
    if len(arr) < 2:
        return None
    try:
        return dtw_fn(arr[:, 0], arr[:, 1:4], arr[:, 4:7])
    except ValueError as exc:
        log.warning("DTW: %s", exc)
        return None


def snapshot(m: Mission) -> dict[str, Any]:
    """The state every subscriber gets (>= 10 Hz) and GET /api/status returns."""
    tel = m.vehicle.telemetry()
    p = tel.position_ned
    out = m.latest
    tr = out.track if out else None
    st = m.vision.stats()
    rec = m.truth.latest
    size = m.vision.frame_size
    c = m.command
    truth_ne = (rec["target"]["n"], rec["target"]["e"]) if rec else None
    return {
        "t": time.time(),
        "vehicle": {
            "connected": tel.connected, "armed": tel.armed, "flight_mode": tel.flight_mode,
            "in_air": tel.in_air, "position_ned": [p.north_m, p.east_m, p.down_m],
            "velocity_ned_m_s": list(tel.velocity_ned_m_s), "yaw_deg": tel.yaw_deg,
            "relative_alt_m": tel.relative_alt_m, "battery": tel.battery_pct, "gps_fix": tel.gps_fix,
            "gps_satellites": tel.gps_satellites, "health_ok": tel.health_ok,
            "local_position_ok": tel.local_position_ok, "error": m.vehicle_error,
        },
        "track": {
            "state": tr.state.value if tr else "idle", "box": tr.box.as_list() if tr and tr.box else None,
            "score": tr.score if tr else None, "frame": tr.frame if tr else None,
            "phase": tr.phase if tr else "idle", "phase_s": tr.phase_s if tr else None,
            "settings": m.vision.session.live_settings() if m.vision.session else None,
            "redetections": tr.redetections if tr else 0, "outline": out.outline if out else None,
            "latency_ms": tr.latency_ms if tr else {},
            "error": m.vision.model_error or (m.vision.session.error if m.vision.session else None),
            "models_ready": m.vision.models_ready.is_set() and m.vision.model_error is None,
        },
        "stream": {
            # a stream that sent nothing for STALE_AFTER_S is not connected, whatever its socket says
            "connected": bool(st and st.connected and not st.stale), "stale": st.stale if st else True,
            "fps": st.fps if st else 0.0,
            "latency_ms": m._latency_ms, "dropped": st.dropped if st else 0,
            "reconnects": st.reconnects if st else 0,
            "age_s": st.last_frame_age_s if st else None,
            "error": (st.error if st else None) or m.vision.source_error,
            "width": size[0] if size else None, "height": size[1] if size else None,
        },
        "offboard": {
            "engaged": m.offboard.state is SessionState.ENGAGED, "state": m.offboard.state.value,
            "reason": m.offboard.reason, "perception": m.perception,
            "stale": m.offboard.stale, "data_age_s": m.offboard.data_age_s(),
            "command": {"forward_m_s": c.forward_m_s, "right_m_s": c.right_m_s, "down_m_s": c.down_m_s,
                        "yawspeed_deg_s": c.yawspeed_deg_s},
        },
        "truth": {
            "drone": [rec["drone"]["n"], rec["drone"]["e"], rec["drone"]["d"]],
            "target": [rec["target"]["n"], rec["target"]["e"], rec["target"]["d"]],
            "visible": rec.get("visible"), "target_box": rec.get("target_box"),
        } if rec else None,
        "target_ground": m.ground.status(time.monotonic(), truth_ne),
        "dtw": m.run.dtw,
        # a run stays "recording" until its summary.json is written (detach -> finish)
        "run": {"id": m.run.recorder.folder.name if m.run.recorder else m.run.finishing,
                "recording": m.run.recorder is not None or m.run.finishing is not None},
        # the page's address of the 3D view: viser itself listens on loopback, relayed by server/api/view3d.py
        "viser_url": "/view3d" if m.viz is not None else None,
        "events": list(m.events)[-15:],
    }  # fmt: skip
