"""The OpenAPI document tells the truth: schemathesis drives every route (fake mission) and checks each answer
against it (status code declared, body in the declared schema, content type, no 5xx)."""

from __future__ import annotations

import pytest

schemathesis = pytest.importorskip("schemathesis")

from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402
from schemathesis.specs.openapi.checks import positive_data_acceptance  # noqa: E402

from server.app import create_app  # noqa: E402
from server.settings import Settings  # noqa: E402
from tests.api.fake_mission import FakeMission  # noqa: E402

TOKEN = "test-token"
APP = create_app(Settings(), mission_factory=FakeMission, token=TOKEN)
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    """The app's lifespan around all the cases (schemathesis's own client does not run it)."""
    with TestClient(APP):
        yield


@schema.parametrize()
@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_every_route_answers_as_documented(case):
    # Every check but positive_data_acceptance: a schema-valid request may still be refused with the
    # documented 422 for what JSON Schema cannot say (a box's x1 > x0, a click inside the frame, a
    # template of at least 8x8 px, min_alt_m < max_alt_m).
    case.call_and_validate(
        headers={"Authorization": f"Bearer {TOKEN}"}, excluded_checks=[positive_data_acceptance]
    )
