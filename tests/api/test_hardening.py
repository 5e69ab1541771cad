"""Hostile input against the API (fake mission): picture bombs, echoed input, URL tokens, foreign Origins."""

from __future__ import annotations

import io
import struct
import time
import zlib

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.pipeline.types import Template
from server.settings import Settings
from tests.api.fake_mission import FakeMission

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WS_PROTOCOLS = ["tar-gcs", "tar-token." + TOKEN.encode().hex()]


@pytest.fixture
def client():
    app = create_app(Settings(), mission_factory=FakeMission, token=TOKEN)
    with TestClient(app) as c:
        yield c


def png_header_only(w: int, h: int) -> bytes:
    """A PNG whose IHDR claims w x h but whose pixel data is garbage: decoding it would fail (415), so a
    413 proves the size was refused from the header alone."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"garbage") + chunk(b"IEND", b"")


def upload(client: TestClient, data: bytes, name: str = "t.png"):
    return client.post("/api/target/template", files={"image": (name, data, "image/png")}, headers=AUTH)


def encoded(ext: str, h: int, w: int) -> bytes:
    img = np.random.default_rng(1).integers(0, 255, (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize(("w", "h"), [(20_000, 20_000), (6_400, 6_400), (100_000, 401)])
def test_a_picture_over_the_pixel_limit_is_413_from_its_header(client, w, h):
    t0 = time.monotonic()
    r = upload(client, png_header_only(w, h))
    assert r.status_code == 413, r.text
    assert time.monotonic() - t0 < 0.5  # the goal; nothing was decoded
    assert client.app.state.mission.queries == []


def test_the_pixel_limit_is_a_setting():
    settings = Settings(server={"template_max_mpx": 0.01})  # 10 000 pixels
    app = create_app(settings, mission_factory=FakeMission, token=TOKEN)
    with TestClient(app) as c:
        assert upload(c, encoded(".png", 100, 101)).status_code == 413
        assert upload(c, encoded(".png", 100, 99)).status_code == 200


def test_a_large_template_is_shrunk_to_the_models_input(client):
    r = upload(client, encoded(".jpg", 1500, 3000), "big.jpg")
    assert r.status_code == 200
    (q,) = client.app.state.mission.queries
    assert isinstance(q, Template)
    assert q.image.shape == (512, 1024, 3)  # SAM's 1024 px long side, aspect kept


@pytest.mark.parametrize("fmt", ["GIF", "TIFF"])
def test_gif_and_tiff_are_415(client, fmt):
    buf = io.BytesIO()
    Image.new("RGB", (64, 64), (200, 10, 10)).save(buf, fmt)
    assert upload(client, buf.getvalue()).status_code == 415


def test_a_truncated_png_is_415(client):
    data = encoded(".png", 64, 64)
    assert upload(client, data[: len(data) // 2]).status_code == 415


def test_status_answers_while_a_picture_decodes(client):
    """The decode runs on the picture pool: the event loop keeps answering."""
    import threading

    y, x = np.indices((4000, 6000))
    blocks = np.stack([(x // 24) % 256, (y // 16) % 256, np.full_like(x, 128)], axis=2).astype(np.uint8)
    data = cv2.imencode(".png", blocks)[1].tobytes()  # 24 MP, 1.4 MB: under both limits, ~1 s to decode
    result: dict[str, int] = {}
    th = threading.Thread(target=lambda: result.update(code=upload(client, data).status_code))
    th.start()
    worst = 0.0
    while th.is_alive():
        t0 = time.monotonic()
        assert client.get("/api/status").status_code == 200
        worst = max(worst, time.monotonic() - t0)
    th.join()
    assert result["code"] == 200
    assert worst < 0.3  # the goal for /api/status during an upload


def _assert_validation_shape(body: dict) -> None:
    assert isinstance(body["detail"], list)
    assert body["detail"]
    for item in body["detail"]:
        assert set(item) == {"loc", "msg", "type"}  # FastAPI's ValidationError without `input`/`ctx`


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("post", "/api/target/click", {"x": 700, "y": 20}),  # the pipeline's refusal
        ("post", "/api/target/click", {"x": "SECRET-VALUE", "y": 1}),
        ("post", "/api/target/box", {"box": [10, 10, 10, 50], "SECRET-KEY": 1}),
        ("post", "/api/target/text", {"text": "SECRET-VALUE" * 20}),  # over 200 characters
        ("put", "/api/settings", {"SECRET-KEY": {"a": 1}}),
        ("put", "/api/settings", {"flight": {"SECRET-KEY": 1}}),
        ("put", "/api/settings", {"flight": {"max_horizontal_m_s": "SECRET-VALUE"}}),
        ("put", "/api/settings", {"flight": {"min_alt_m": 29.5}}),  # takeoff_alt_m 5 now outside
    ],
)
def test_422s_keep_the_validation_shape_and_never_echo(client, method, path, body):
    r = getattr(client, method)(path, json=body, headers=AUTH)
    assert r.status_code == 422
    _assert_validation_shape(r.json())
    for echoed in ("SECRET", "700", "29.5"):
        assert echoed not in r.text


def test_a_settings_refusal_names_the_field(client):
    r = client.put("/api/settings", json={"flight": {"max_horizontal_m_s": 99}}, headers=AUTH)
    assert r.json()["detail"][0]["loc"] == ["body", "flight", "max_horizontal_m_s"]


def test_unknown_run_is_not_echoed(client):
    r = client.get("/api/runs/SECRET-RUN", headers=AUTH)
    assert r.status_code == 404
    assert "SECRET" not in r.text


def test_every_error_code_is_in_the_openapi_document(client):
    paths = client.get("/openapi.json").json()["paths"]
    template = paths["/api/target/template"]["post"]["responses"]
    assert set(template) >= {"401", "403", "409", "413", "415", "422"}
    assert set(paths["/api/runs/{run_id}"]["get"]["responses"]) >= {"401", "403", "404", "422"}
    assert set(paths["/api/flight/{action}"]["post"]["responses"]) >= {"401", "403", "409", "422"}


def test_rest_refuses_a_token_in_the_url(client):
    assert client.get(f"/api/settings?token={TOKEN}").status_code == 401
    assert client.get("/api/settings", headers={"X-TAR-Token": TOKEN}).status_code == 401


@pytest.mark.parametrize(
    ("url", "protocols", "headers"),
    [
        (f"/ws/state?token={TOKEN}", None, {}),  # the long-lived token in a URL: no more
        ("/ws/state", ["tar-gcs", "tar-token." + b"wrong".hex()], {}),
        ("/ws/state", ["tar-gcs", "tar-token.zz"], {}),  # not hex
        ("/ws/video", WS_PROTOCOLS, {"Origin": "http://evil.example"}),
        ("/ws/state", WS_PROTOCOLS, {"Origin": "http://testserver.evil.example"}),
    ],
)
def test_websockets_refuse_url_tokens_and_foreign_origins(client, url, protocols, headers):
    connect = client.websocket_connect(url, subprotocols=protocols, headers=headers)
    with pytest.raises(WebSocketDisconnect) as info, connect as ws:
        ws.receive_text()
    assert info.value.code == 1008


def test_websocket_from_the_page_origin(client):
    with client.websocket_connect(
        "/ws/state", subprotocols=WS_PROTOCOLS, headers={"Origin": "http://testserver"}
    ) as ws:
        assert ws.receive_text()


class EndlessVideoMission(FakeMission):
    """Frames every 20 ms until the client goes away (FakeMission's end after two)."""

    async def frames(self):
        import asyncio

        jpeg = cv2.imencode(".jpg", np.zeros((48, 64, 3), np.uint8))[1].tobytes()
        i = 0
        while True:
            yield {"frame": i, "capture_wall_ms": 0}, jpeg
            i += 1
            await asyncio.sleep(0.02)


def test_video_clients_are_capped():
    settings = Settings(server={"max_video_clients": 2})
    app = create_app(settings, mission_factory=EndlessVideoMission, token=TOKEN)
    with TestClient(app) as c:
        with (
            c.websocket_connect("/ws/video", subprotocols=WS_PROTOCOLS) as a,
            c.websocket_connect("/ws/video", subprotocols=WS_PROTOCOLS) as b,
        ):
            a.receive_bytes()
            b.receive_bytes()
            third = c.websocket_connect("/ws/video", subprotocols=WS_PROTOCOLS)
            with pytest.raises(WebSocketDisconnect) as info, third as ws:
                ws.receive_bytes()
            assert info.value.code == 1013
        with c.websocket_connect("/ws/video", subprotocols=WS_PROTOCOLS) as again:  # slots freed
            assert again.receive_bytes()
