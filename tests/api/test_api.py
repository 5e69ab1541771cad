"""API tests with TestClient (lifespan running) and a fake mission: every endpoint and its bad inputs."""

from __future__ import annotations

import io
import json
import struct

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.pipeline.types import Box, Click, Template
from server.settings import Settings
from tests.api.fake_mission import FakeMission

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def client():
    app = create_app(Settings(), mission_factory=FakeMission, token=TOKEN)
    with TestClient(app) as c:
        yield c
    assert app.state.mission.stopped


def mission(client: TestClient) -> FakeMission:
    return client.app.state.mission


def png_bytes(h: int = 64, w: int = 48) -> bytes:
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def test_status_needs_no_token(client):
    r = client.get("/api/status")
    assert r.status_code == 200
    body = r.json()
    assert {"vehicle", "track", "stream"} <= body.keys()
    assert body["vehicle"]["connected"] is True


def test_index_and_static_served(client):
    r = client.get("/")
    assert r.status_code == 200
    assert 'data-testid="video"' in r.text
    assert client.get("/static/app.js").status_code == 200


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("post", "/api/target/click"),
        ("post", "/api/target/box"),
        ("post", "/api/target/text"),
        ("delete", "/api/target"),
        ("post", "/api/flight/arm"),
        ("get", "/api/settings"),
        ("get", "/api/runs"),
    ],
)
def test_control_requires_token(client, method, path):
    assert getattr(client, method)(path).status_code == 401
    assert getattr(client, method)(path, headers={"Authorization": "Bearer nope"}).status_code == 403
    assert mission(client).actions == []


def test_click_and_box_reach_the_mission(client):
    assert client.post("/api/target/click", json={"x": 10, "y": 20}, headers=AUTH).status_code == 200
    r = client.post("/api/target/box", json={"box": [10, 20, 110, 220]}, headers=AUTH)
    assert r.status_code == 200
    assert mission(client).queries == [Click(10, 20), Box(10, 20, 110, 220)]


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/api/target/click", {"x": 700, "y": 20}),  # outside the 640x480 frame
        ("/api/target/click", {"x": "a", "y": 1}),
        ("/api/target/click", {"x": 1}),
        ("/api/target/box", {"box": [10, 10, 10, 50]}),  # empty
        ("/api/target/box", {"box": [1, 2, 3]}),
    ],
)
def test_bad_queries_are_422(client, path, body):
    r = client.post(path, json=body, headers=AUTH)
    assert r.status_code == 422
    assert mission(client).queries == []


def test_malformed_json_is_422(client):
    r = client.post(
        "/api/target/click", content=b"{not json", headers={**AUTH, "Content-Type": "application/json"}
    )
    assert r.status_code == 422


def test_template_upload(client):
    r = client.post(
        "/api/target/template", files={"image": ("t.png", png_bytes(), "image/png")}, headers=AUTH
    )
    assert r.status_code == 200
    (q,) = mission(client).queries
    assert isinstance(q, Template)
    assert q.image.shape == (64, 48, 3)


def test_template_not_an_image_is_415(client):
    r = client.post("/api/target/template", files={"image": ("t.png", b"hello", "image/png")}, headers=AUTH)
    assert r.status_code == 415
    assert mission(client).queries == []


def test_template_too_large_is_413(client):
    big = io.BytesIO(b"\0" * (10 * 1024 * 1024 + 10))
    r = client.post("/api/target/template", files={"image": ("big.png", big, "image/png")}, headers=AUTH)
    assert r.status_code == 413


def test_template_too_small_is_422(client):
    r = client.post(
        "/api/target/template", files={"image": ("t.png", png_bytes(4, 4), "image/png")}, headers=AUTH
    )
    assert r.status_code == 422


def test_clear_target(client):
    client.post("/api/target/click", json={"x": 10, "y": 20}, headers=AUTH)
    assert client.delete("/api/target", headers=AUTH).status_code == 200
    assert mission(client).queries == []


@pytest.mark.parametrize("action", ["arm", "disarm", "takeoff", "land", "rtl", "hold", "engage", "disengage"])
def test_flight_actions(client, action):
    assert client.post(f"/api/flight/{action}", headers=AUTH).status_code == 200
    assert mission(client).actions == [action]


def test_unknown_flight_action_is_422(client):
    assert client.post("/api/flight/selfdestruct", headers=AUTH).status_code == 422


def test_refused_flight_action_is_409_with_reason(client):
    mission(client).refuse.add("engage")
    r = client.post("/api/flight/engage", headers=AUTH)
    assert r.status_code == 409
    assert "refused" in r.json()["detail"]


def test_settings_get_and_put(client):
    r = client.get("/api/settings", headers=AUTH)
    assert r.status_code == 200
    assert "flight" in r.json()["values"]
    assert "vision.redetect" in r.json()["choices"]
    r = client.put("/api/settings", json={"flight": {"max_horizontal_m_s": 1.5}}, headers=AUTH)
    assert r.status_code == 200
    assert r.json()["values"]["flight"]["max_horizontal_m_s"] == 1.5


@pytest.mark.parametrize(
    "patch",
    [
        {"flight": {"max_horizontal_m_s": 99}},  # above the safety cap
        {"flight": {"no_such_field": 1}},
        {"server": {"port": 1}},  # not editable at run time
        {"flight": 3},
    ],
)
def test_unsafe_or_bad_settings_are_422(client, patch):
    before = mission(client).settings
    r = client.put("/api/settings", json=patch, headers=AUTH)
    assert r.status_code == 422
    assert mission(client).settings == before


def test_runs(client):
    assert client.get("/api/runs", headers=AUTH).json()["runs"][0]["id"] == "run-1"
    assert client.get("/api/runs/run-1", headers=AUTH).status_code == 200
    assert client.get("/api/runs/nope", headers=AUTH).status_code == 404


def test_run_replay(client):
    assert client.post("/api/runs/run-1/replay").status_code == 401
    r = client.post("/api/runs/run-1/replay", headers=AUTH)
    assert r.status_code == 200
    assert r.json()["replayed"] is True
    assert mission(client).actions == ["replay run-1"]
    assert client.post("/api/runs/nope/replay", headers=AUTH).status_code == 404


WS_PROTOCOLS = ["tar-gcs", "tar-token." + TOKEN.encode().hex()]


def test_state_websocket(client):
    with client.websocket_connect("/ws/state", subprotocols=WS_PROTOCOLS) as ws:
        assert ws.accepted_subprotocol == "tar-gcs"  # never the token back
        snap = json.loads(ws.receive_text())
    assert snap["track"]["state"] == "idle"


def test_video_websocket_frames(client):
    with client.websocket_connect("/ws/video", subprotocols=WS_PROTOCOLS) as ws:
        msg = ws.receive_bytes()
    (hlen,) = struct.unpack("<I", msg[:4])
    header = json.loads(msg[4 : 4 + hlen])
    img = cv2.imdecode(np.frombuffer(msg[4 + hlen :], np.uint8), cv2.IMREAD_COLOR)
    assert header["frame"] == 0
    assert img.shape == (480, 640, 3)


def test_websocket_without_token_is_closed(client):
    with pytest.raises(WebSocketDisconnect) as info, client.websocket_connect("/ws/state") as ws:
        ws.receive_text()
    assert info.value.code == 1008


def test_nan_in_json_is_422_not_500(client):
    headers = {**AUTH, "Content-Type": "application/json"}
    r = client.post("/api/target/box", content=b'{"box": [NaN, 1, 2, 3]}', headers=headers)
    assert r.status_code == 422
    assert "NaN" not in r.text  # the input is never echoed
    assert mission(client).queries == []


def test_oversized_json_body_is_413(client):
    r = client.post("/api/target/box", json={"box": list(range(100_000))}, headers=AUTH)
    assert r.status_code == 413
    assert mission(client).queries == []


def test_oversized_body_without_length_is_413(client):
    def chunks():
        for _ in range(100):
            yield b"[" * 1024

    headers = {**AUTH, "Content-Type": "application/json"}
    r = client.post("/api/target/box", content=chunks(), headers=headers)
    assert r.status_code == 413


def test_validation_error_names_the_field(client):
    r = client.post("/api/target/click", json={"x": 1}, headers=AUTH)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][-1] == "y"
