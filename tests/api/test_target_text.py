"""POST /api/target/text with TestClient (lifespan running) and the fake mission: what reaches the mission,
what is refused before it, and how the pipeline's refusals are answered."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.pipeline.errors import PipelineError, QueryError
from server.pipeline.types import Query, Text
from server.settings import Settings
from tests.api.fake_mission import FakeMission

TOKEN = "test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
URL = "/api/target/text"
# what the pipeline says when no CLIP checkpoint is configured (its wording may change; the API passes it on)
NO_CLIP = "text queries need a CLIP checkpoint: set models.clip_dir to its folder"


@pytest.fixture
def client():
    app = create_app(Settings(), mission_factory=FakeMission, token=TOKEN)
    with TestClient(app) as c:
        yield c


def mission(client: TestClient) -> FakeMission:
    return client.app.state.mission


def raising(exc: Exception):
    """A stand-in for FakeMission.set_target that refuses every query with `exc`."""

    async def set_target(query: Query, frame: int | None = None) -> None:
        raise exc

    return set_target


@pytest.mark.parametrize(
    ("sent", "received"),
    [
        ("the red car", "the red car"),
        ("  the red car \n\t", "the red car"),
        ("x", "x"),
        ("y" * 200, "y" * 200),
        ("  " + "z" * 200 + "  ", "z" * 200),  # the length counts once stripped
    ],
)
def test_a_text_reaches_the_mission_stripped(client, sent, received):
    r = client.post(URL, json={"text": sent}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json() == {"ok": True, "action": "text", "detail": "query queued; watch track.state"}
    assert mission(client).queries == [Text(received)]


@pytest.mark.parametrize(
    ("body", "loc", "kind"),
    [
        ({"text": ""}, ["body", "text"], "string_too_short"),
        ({"text": "   \t\n "}, ["body", "text"], "string_too_short"),
        ({"text": "x" * 201}, ["body", "text"], "string_too_long"),
        ({"text": 5}, ["body", "text"], "string_type"),
        ({"text": ["a car"]}, ["body", "text"], "string_type"),
        ({}, ["body", "text"], "missing"),
        ({"text": "a car", "frame": 3}, ["body"], "extra_forbidden"),
    ],
)
def test_a_bad_text_is_422_and_reaches_nothing(client, body, loc, kind):
    r = client.post(URL, json=body, headers=AUTH)
    assert r.status_code == 422
    assert [(e["loc"], e["type"]) for e in r.json()["detail"]] == [(loc, kind)]
    assert mission(client).queries == []


def test_without_a_text_model_it_is_501_with_the_pipelines_message(client):
    mission(client).text_unsupported = NO_CLIP
    r = client.post(URL, json={"text": "the red car"}, headers=AUTH)
    assert r.status_code == 501
    assert r.json() == {"detail": NO_CLIP}
    assert mission(client).queries == []


def test_other_queries_still_work_when_text_is_unsupported(client):
    mission(client).text_unsupported = NO_CLIP
    assert client.post("/api/target/click", json={"x": 10, "y": 20}, headers=AUTH).status_code == 200
    assert len(mission(client).queries) == 1


def test_a_refused_text_is_422_without_the_text(client, monkeypatch):
    secret = "SECRET-DESCRIPTION"
    monkeypatch.setattr(mission(client), "set_target", raising(QueryError(f"text {secret!r} is too long")))
    r = client.post(URL, json={"text": secret}, headers=AUTH)
    assert r.status_code == 422
    (error,) = r.json()["detail"]
    assert error["loc"] == ["body"]
    assert error["msg"] == "the text cannot be used as a query: describe the target in a few plain words"
    assert secret not in r.text


def test_a_text_before_the_models_are_ready_is_409_with_the_reason(client, monkeypatch):
    reason = "models not loaded yet: wait for track.models_ready"
    monkeypatch.setattr(mission(client), "set_target", raising(PipelineError(reason)))
    r = client.post(URL, json={"text": "the red car"}, headers=AUTH)
    assert r.status_code == 409
    assert r.json() == {"detail": reason}


@pytest.mark.parametrize(("headers", "code"), [({}, 401), ({"Authorization": "Bearer nope"}, 403)])
def test_a_text_needs_the_operator_token(client, headers, code):
    r = client.post(URL, json={"text": "the red car"}, headers=headers)
    assert r.status_code == code
    assert mission(client).queries == []


def test_the_text_route_declares_its_answers(client):
    route = client.get("/openapi.json").json()["paths"][URL]["post"]
    assert set(route["responses"]) >= {"200", "401", "403", "409", "422", "501"}
    assert route["responses"]["501"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ErrorBody"
    }
    body = route["requestBody"]["content"]["application/json"]["schema"]["$ref"].rsplit("/", 1)[-1]
    text = client.get("/openapi.json").json()["components"]["schemas"][body]["properties"]["text"]
    assert (text["type"], text["minLength"], text["maxLength"]) == ("string", 1, 200)
