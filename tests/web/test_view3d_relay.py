"""The 3D view relay (server/api/view3d.py) against a real viser scene, through a real uvicorn server.

viser has no authentication of its own and listens on loopback; the app serves its page and relays its
WebSocket only to a browser that got the 3D view's cookie with the operator token.
"""

from __future__ import annotations

import httpx
import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.api.view3d import COOKIE, cookie_value
from tests.web.conftest import Gcs

VISER_PROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def relayed(gcs_with_viser: Gcs) -> Gcs:
    return gcs_with_viser


def _ws_url(g: Gcs) -> str:
    return g.url.replace("http://", "ws://") + "/view3d"


def test_the_session_cookie_needs_the_token_and_is_not_the_token(relayed: Gcs) -> None:
    url = relayed.url + "/api/view3d/session"
    assert httpx.post(url).status_code == 401
    assert httpx.post(url, headers={"Authorization": "Bearer wrong"}).status_code == 403
    r = httpx.post(url, headers={"Authorization": f"Bearer {relayed.token}"})
    assert r.status_code == 204, r.text
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{COOKIE}={cookie_value(relayed.token)};"), cookie
    assert relayed.token not in cookie
    for attribute in ("HttpOnly", "SameSite=strict", "Path=/view3d"):
        assert attribute.lower() in cookie.lower(), cookie


def test_the_page_is_relayed_only_with_the_cookie(relayed: Gcs) -> None:
    assert httpx.get(relayed.url + "/view3d/").status_code == 401
    wrong = httpx.get(relayed.url + "/view3d/", cookies={COOKIE: cookie_value("not the token")})
    assert wrong.status_code == 401
    r = httpx.get(relayed.url + "/view3d/", cookies={COOKIE: cookie_value(relayed.token)})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in r.text


def test_the_scene_websocket_is_relayed_with_the_cookie(relayed: Gcs) -> None:
    cookie = {"Cookie": f"{COOKIE}={cookie_value(relayed.token)}"}
    with connect(_ws_url(relayed), subprotocols=[VISER_PROTOCOL], additional_headers=cookie) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == VISER_PROTOCOL
        first = ws.recv(timeout=10.0)
        assert isinstance(first, bytes)  # viser's msgpack scene messages
        assert len(first) > 0


@pytest.mark.parametrize(
    "headers",
    [
        {},  # no cookie
        {"Cookie": f"{COOKIE}={cookie_value('not the token')}"},
        {"Origin": "http://evil.example"},  # the right cookie from another site's page
    ],
    ids=["no-cookie", "wrong-cookie", "foreign-origin"],
)
def test_the_scene_websocket_is_refused_otherwise(relayed: Gcs, headers: dict[str, str]) -> None:
    if "Origin" in headers:
        headers = {**headers, "Cookie": f"{COOKIE}={cookie_value(relayed.token)}"}
    with pytest.raises(InvalidStatus) as refused:
        connect(_ws_url(relayed), subprotocols=[VISER_PROTOCOL], additional_headers=headers).close()  # type: ignore[list-item]
    assert refused.value.response.status_code == 403


def test_a_gcs_without_a_3d_view_says_so(gcs: Gcs) -> None:
    r = httpx.post(gcs.url + "/api/view3d/session", headers={"Authorization": f"Bearer {gcs.token}"})
    assert r.status_code == 404
    assert "no 3D view" in r.json()["detail"]
