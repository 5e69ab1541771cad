"""`tar-gcs serve` as a real uvicorn process against a real `tar-sim` process, perception on the real models.

One simulator and one server per module (the tests run in file order and share the flight: the box query
needs the drone in the air to see the target). A second server with no vehicle at all checks that the GCS
still serves and says why actions are refused.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from mavudp.link import free_udp_port
from server.evaluation.records import load_run
from server.experiments.sim_process import free_tcp_port
from tests.sim_process import GcsProcess, SimProcess

pytestmark = pytest.mark.slow

TOKEN = "e2e-test-token"
# A slow target that stays in view of the hovering drone while the models acquire it (seconds on CI).
CLIENTS = 2  # hammering threads (each sends its next request as soon as the last one is answered)
SLOW_TARGET = {"target": {"motion": {"speed_m_s": 0.2, "length_m": 3.0, "amplitude_m": 0.5}}}


@pytest.fixture(scope="module")
def sim() -> Iterator[SimProcess]:
    with SimProcess("apriltag_sine", overrides=SLOW_TARGET) as s:
        yield s


@pytest.fixture(scope="module")
def gcs(sim: SimProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[GcsProcess]:
    folder = tmp_path_factory.mktemp("gcs")
    # A long hold_after_s: a tracker flicker on a loaded CI machine must not end the follow mid-test.
    with GcsProcess(sim.gcs_config(folder, flight={"hold_after_s": 8.0}), TOKEN) as g:
        g.runs_dir = folder / "runs"  # type: ignore[attr-defined]
        yield g


def status(g: GcsProcess) -> dict[str, Any]:
    r = httpx.get(g.url + "/api/status", timeout=5.0)
    assert r.status_code == 200
    return r.json()


def wait_status(
    g: GcsProcess, pred: Callable[[dict[str, Any]], bool], timeout_s: float, what: str
) -> dict[str, Any]:
    end = time.monotonic() + timeout_s
    while True:
        s = status(g)
        if pred(s):
            return s
        if time.monotonic() > end:
            brief = {k: s[k] for k in ("vehicle", "track", "stream", "offboard")}
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}: {brief}")
        time.sleep(0.1)


def on_target(s: dict[str, Any]) -> bool:
    """Tracking, with the tracked box's centre within 40 px of the truth box's."""
    box, truth = s["track"]["box"], (s["truth"] or {}).get("target_box")
    if s["track"]["state"] != "tracking" or not box or not truth:
        return False
    centre = lambda b: ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0)  # noqa: E731
    return math.dist(centre(box), centre(truth)) < 40.0


def act(g: GcsProcess, action: str) -> httpx.Response:
    return httpx.post(f"{g.url}/api/flight/{action}", headers=g.headers, timeout=15.0)


def test_status_needs_no_token_and_reports_the_parts(gcs: GcsProcess) -> None:
    s = wait_status(
        gcs, lambda s: s["vehicle"]["connected"] and s["stream"]["connected"] and s["stream"]["fps"] > 10, 30,
        "vehicle and stream up",
    )  # fmt: skip
    assert set(s["vehicle"]) >= {"connected", "armed", "flight_mode", "in_air", "position_ned", "battery"}
    assert set(s["track"]) >= {"state", "box", "score", "phase", "phase_s"}
    assert set(s["stream"]) >= {"fps", "latency_ms"}
    assert (s["stream"]["width"], s["stream"]["height"]) == (640, 480)
    assert s["truth"] is not None


@pytest.mark.parametrize(
    ("headers", "code"),
    [({}, 401), ({"Authorization": "Bearer wrong"}, 403), ({"X-Tar-Token": TOKEN}, 401)],
)
def test_control_needs_the_token(gcs: GcsProcess, headers: dict[str, str], code: int) -> None:
    assert httpx.post(gcs.url + "/api/flight/hold", headers=headers).status_code == code
    assert httpx.get(gcs.url + "/api/runs", headers=headers).status_code == code
    assert httpx.get(gcs.url + "/api/runs", headers=gcs.headers).status_code == 200


def test_websockets_refuse_a_missing_or_wrong_token(gcs: GcsProcess) -> None:
    wrong = ["tar-gcs", "tar-token." + b"wrong".hex()]
    for path, protocols in (("/ws/state", None), (f"/ws/video?token={TOKEN}", None), ("/ws/state", wrong)):
        with (
            pytest.raises(InvalidStatus),
            connect(gcs.ws_url + path, open_timeout=10, subprotocols=protocols),
        ):
            pass
    foreign = {"Origin": "http://evil.example"}
    with (
        pytest.raises(InvalidStatus),
        connect(
            gcs.ws_url + "/ws/state",
            open_timeout=10,
            subprotocols=gcs.ws_protocols,
            additional_headers=foreign,
        ),
    ):
        pass


def _receive(url: str, seconds: float, protocols: list[str]) -> list[tuple[float, Any]]:
    out = []
    with connect(url, open_timeout=10, max_size=2**24, subprotocols=protocols) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = ws.recv(timeout=5)
            out.append((time.time(), msg))  # the arrival time, taken after recv() returned
    return out


def test_state_websocket_at_10_hz_or_more(gcs: GcsProcess) -> None:
    msgs = _receive(f"{gcs.ws_url}/ws/state", 3.0, gcs.ws_protocols)
    times = [t for t, _ in msgs[1:]]  # the first one is the latest snapshot, handed over at once
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate >= 10.0, f"state at {rate:.1f} Hz"
    snaps = [json.loads(m) for _, m in msgs]
    assert all({"vehicle", "track", "stream", "offboard"} <= set(s) for s in snaps)
    assert snaps[-1]["t"] > snaps[0]["t"]


def test_video_websocket_streams_jpeg_frames(gcs: GcsProcess) -> None:
    msgs = _receive(f"{gcs.ws_url}/ws/video", 3.0, gcs.ws_protocols)
    frames, lags = [], []
    for t, data in msgs:
        (n,) = struct.unpack("<I", data[:4])
        header = json.loads(data[4 : 4 + n])
        frames.append(header["frame"])
        lags.append(t * 1000.0 - header["capture_wall_ms"])
        last = data[4 + n :]
    image = cv2.imdecode(np.frombuffer(last, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)
    assert frames == sorted(frames)
    assert len(set(frames)) / 3.0 >= 10.0, f"{len(set(frames))} frames in 3 s"
    assert float(np.median(lags)) < 1000.0, f"frames arrive {np.median(lags):.0f} ms after capture"


def _bad_requests(g: GcsProcess) -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path, httpx kwargs) of requests that must each be refused with a 4xx."""
    h, j = g.headers, {**g.headers, "Content-Type": "application/json"}
    return [
        ("POST", "/api/target/box", {"headers": j, "content": b"{not json"}),
        ("POST", "/api/target/box", {"headers": h, "json": {"box": [1, 2, 3]}}),
        ("POST", "/api/target/box", {"headers": h, "json": {"box": [5000, 5000, 6000, 6000]}}),
        ("POST", "/api/target/box", {"headers": h, "json": {"box": list(range(2000))}}),
        ("POST", "/api/target/click", {"headers": h, "json": {"x": "left", "y": 3}}),
        ("POST", "/api/target/click", {"headers": h, "json": {"x": -5, "y": 1e9}}),
        ("POST", "/api/target/template", {"headers": h, "files": {"image": ("a.png", b"not a png")}}),
        ("POST", "/api/target/template", {"headers": h, "data": {"image": "text"}}),
        ("POST", "/api/flight/explode", {"headers": h}),
        ("PUT", "/api/settings", {"headers": h, "json": {"flight": {"max_horizontal_m_s": 1e6}}}),
        ("PUT", "/api/settings", {"headers": h, "json": {"server": {"port": 1}}}),
        ("PUT", "/api/settings", {"headers": h, "json": [1, 2]}),
        ("POST", "/api/flight/land", {"headers": {"Authorization": "Bearer nope"}}),
        ("DELETE", "/api/target", {}),
        ("GET", "/api/runs/..%2F..%2Fetc", {"headers": h}),
    ]


def _hammer(g: GcsProcess, seconds: float) -> list[tuple[str, int]]:
    """Send the bad requests round-robin from CLIENTS threads for `seconds`; returns (path, status)s."""
    bad, results, stop = _bad_requests(g), [], threading.Event()

    def worker(k: int) -> None:
        with httpx.Client(base_url=g.url, timeout=10.0) as c:
            i = k
            while not stop.is_set():
                method, path, kw = bad[i % len(bad)]
                try:
                    results.append((path, c.request(method, path, **kw).status_code))
                except httpx.TimeoutException:
                    results.append((path, -1))
                i += 1

    with ThreadPoolExecutor(CLIENTS) as pool:
        futures = [pool.submit(worker, k) for k in range(CLIENTS)]
        time.sleep(seconds)
        stop.set()
        for f in futures:
            f.result()
    return results


def test_box_query_from_the_truth_box_tracks_the_target(gcs: GcsProcess) -> None:
    wait_status(gcs, lambda s: s["vehicle"]["health_ok"], 20, "vehicle healthy")
    r = act(gcs, "arm")
    assert r.status_code == 200, r.text
    assert act(gcs, "takeoff").status_code == 200
    wait_status(gcs, lambda s: s["vehicle"]["relative_alt_m"] > 5.5, 20, "at 6 m")
    s = wait_status(gcs, lambda s: s["track"]["models_ready"] and s["truth"]["visible"], 60, "models loaded")
    r = httpx.post(gcs.url + "/api/target/box", headers=gcs.headers, json={"box": s["truth"]["target_box"]})
    assert r.status_code == 200, r.text
    # The operator's box is tracked from the frame it was drawn on, before the models have looked at it.
    first = wait_status(gcs, lambda s: s["track"]["state"] == "tracking", 60, "tracking")
    assert first["track"]["phase"] in ("confirming", "tracking")
    wait_status(gcs, on_target, 60, "tracking the target (box within 40 px of the truth)")
    verified = wait_status(gcs, lambda s: s["track"]["phase"] == "tracking", 60, "the first check passed")
    assert 0.5 <= verified["track"]["score"] <= 1.0  # the calibrated confidence


def test_vision_settings_change_live_or_are_refused(gcs: GcsProcess) -> None:
    wait_status(gcs, lambda s: s["track"]["settings"] is not None, 60, "a tracking session")
    r = httpx.put(gcs.url + "/api/settings", headers=gcs.headers, json={"vision": {"tau_frames": 30}})
    assert r.status_code == 200, r.text
    s = wait_status(gcs, lambda s: s["track"]["settings"]["tau_frames"] == 30, 5, "tau_frames 30 live")
    assert s["track"]["settings"]["redetect"] == "auto"
    r = httpx.put(gcs.url + "/api/settings", headers=gcs.headers, json={"vision": {"memory_size": 8}})
    assert r.status_code == 422, r.text
    assert "memory_size cannot change" in r.text
    assert status(gcs)["track"]["settings"]["memory_size"] == 32  # nothing changed
    r = httpx.put(gcs.url + "/api/settings", headers=gcs.headers, json={"vision": {"tau_frames": 10}})
    assert r.status_code == 200, r.text


def setpoint_times(g: GcsProcess, run_id: str, t0: float, t1: float) -> np.ndarray:
    """Send times (GCS wall clock, s) of the setpoints the run recorded between t0 and t1."""
    time.sleep(0.7)  # the recorder flushes every 0.5 s
    t = load_run(g.runs_dir / run_id).streams["commands"]["t"]  # type: ignore[attr-defined]
    return t[(t >= t0) & (t <= t1)]


def setpoint_rate(t: np.ndarray) -> tuple[float, float]:
    """(mean rate Hz, longest gap s) of a sorted array of send times."""
    assert len(t) > 2, "hardly any setpoints were sent"
    return (len(t) - 1) / (t[-1] - t[0]), float(np.max(np.diff(t)))


def test_bad_input_cannot_stop_the_setpoints(gcs: GcsProcess) -> None:
    r = act(gcs, "engage")
    assert r.status_code == 200, r.text
    run_id = wait_status(gcs, lambda s: s["offboard"]["engaged"] and s["run"]["id"], 5, "engaged")["run"][
        "id"
    ]
    tb = time.time()
    time.sleep(3.0)
    t0 = time.time()
    results = _hammer(gcs, 4.0)
    t1 = time.time()
    assert len(results) > 20, results
    server_errors = sorted({(p, c) for p, c in results if not 400 <= c < 500})
    assert server_errors == [], f"not refused with a 4xx: {server_errors}"
    s = status(gcs)
    assert s["offboard"]["engaged"], f"the follow stopped: {s['offboard']['reason']}"
    base_hz, base_gap = setpoint_rate(setpoint_times(gcs, run_id, tb, t0))
    hz, gap = setpoint_rate(setpoint_times(gcs, run_id, t0, t1))
    # 20 Hz, or (on a machine too loaded to give 25 Hz even in peace) no worse than 75 % of the calm rate.
    want = min(20.0, 0.75 * base_hz)
    assert hz >= want, f"setpoints at {hz:.1f} Hz while hammered, {base_hz:.1f} Hz before"
    assert gap < max(0.3, 1.5 * base_gap), f"a {gap:.2f} s gap while hammered ({base_gap:.2f} s before)"


def test_stop_holds_and_closes_the_run(gcs: GcsProcess) -> None:
    s = status(gcs)
    assert s["offboard"]["engaged"], f"needs the follow of the previous tests: {s['offboard']['reason']}"
    t_stop = time.monotonic()
    assert act(gcs, "hold").status_code == 200
    wait_status(gcs, lambda s: s["vehicle"]["flight_mode"] == "HOLD" and not s["run"]["recording"], 5, "Hold")
    assert time.monotonic() - t_stop < 5.0
    run = load_run(gcs.runs_dir / s["run"]["id"])  # type: ignore[attr-defined]
    assert run.summary is not None
    assert run.summary["reason"] == "operator STOP"
    assert run.summary["frames"] > 0
    assert run.summary["tracked_fraction"] > 0.0  # how much is a perception-quality number, not STOP's
    r = httpx.get(f"{gcs.url}/api/runs/{run.id}", headers=gcs.headers)
    assert r.status_code == 200
    assert r.json()["summary"]["reason"] == "operator STOP"


def test_a_text_query_without_clip_is_refused_and_changes_nothing(gcs: GcsProcess) -> None:
    before = status(gcs)["track"]
    r = httpx.post(
        gcs.url + "/api/target/text", headers=gcs.headers, json={"text": "the apriltag"}, timeout=10
    )
    assert r.status_code == 501
    assert "set models.clip_dir" in r.json()["detail"]
    time.sleep(0.5)
    after = status(gcs)["track"]
    assert after["state"] == before["state"]
    assert after["error"] == before["error"]


def test_nan_in_a_json_body_is_a_422(gcs: GcsProcess) -> None:
    headers = {**gcs.headers, "Content-Type": "application/json"}
    r = httpx.post(gcs.url + "/api/target/box", headers=headers, content=b'{"box": [NaN, 1, 2, 3]}')
    assert r.status_code == 422


def test_a_huge_malformed_body_cannot_stall_the_setpoints(gcs: GcsProcess) -> None:
    r = act(gcs, "engage")
    assert r.status_code == 200, f"{r.text}; server log: {' | '.join(gcs.output[-8:])}"
    s = wait_status(gcs, lambda s: s["offboard"]["engaged"] and s["run"]["id"], 5, "engaged")
    try:
        t0 = time.time()
        r = httpx.post(gcs.url + "/api/target/box", headers=gcs.headers, json={"box": list(range(1_000_000))})
        t1 = time.time()
        assert r.status_code == 413  # refused by size before parsing
        assert status(gcs)["offboard"]["engaged"], "the follow stopped"
        _, gap = setpoint_rate(setpoint_times(gcs, s["run"]["id"], t0 - 0.5, t1 + 0.5))
        assert gap < 0.3, f"a {gap:.2f} s gap in the setpoint stream"
    finally:
        act(gcs, "hold")


def test_a_vehicle_that_never_answers(tmp_path: Path) -> None:
    cfg = tmp_path / "gcs.yaml"
    cfg.write_text(
        json.dumps(
            {
                "connection": {
                    "video_url": f"rtsp://127.0.0.1:{free_tcp_port()}/live",
                    "mavlink_url": f"udpin://127.0.0.1:{free_udp_port()}",
                    "connect_timeout_s": 1.0,
                },
                "server": {"runs_dir": str(tmp_path / "runs"), "viser_port": free_tcp_port()},
            }
        )
    )
    with GcsProcess(cfg, TOKEN) as g:
        s = wait_status(g, lambda s: s["vehicle"]["error"] and s["stream"]["error"], 20, "errors reported")
        assert not s["vehicle"]["connected"]
        assert not s["stream"]["connected"]
        for action in ("arm", "takeoff", "engage"):
            r = act(g, action)
            assert r.status_code == 409, (action, r.text)
            assert r.json()["detail"], action
        r = httpx.post(g.url + "/api/target/box", headers=g.headers, json={"box": [1, 2, 30, 40]})
        assert r.status_code == 409
        assert "frame" in r.json()["detail"]
        assert act(g, "hold").status_code in (200, 409)
        assert status(g)["vehicle"]["connected"] is False
