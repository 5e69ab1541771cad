"""GET /api/status's schema (server.api.status_model) is what the mission's snapshot holds."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from server.api.status_model import StatusResponse
from server.mission import Mission
from server.settings import Settings


def test_the_snapshot_of_a_mission_that_has_not_started_fits_the_schema(tmp_path: Path) -> None:
    snap = Mission(Settings(), viz=False, runs_dir=tmp_path).snapshot()
    status = StatusResponse.model_validate(snap)
    assert status.track.state == "idle"
    assert status.vehicle.connected is False
    assert status.truth is None
    assert status.run.recording is False


def test_a_key_the_schema_does_not_name_is_refused(tmp_path: Path) -> None:
    snap = Mission(Settings(), viz=False, runs_dir=tmp_path).snapshot()
    snap["stream"]["new_field"] = 1
    with pytest.raises(ValidationError, match="new_field"):
        StatusResponse.model_validate(snap)
    del snap["stream"]["new_field"]
    del snap["offboard"]["command"]
    with pytest.raises(ValidationError, match="command"):
        StatusResponse.model_validate(snap)


def test_the_openapi_document_describes_the_status(tmp_path: Path) -> None:
    from server.app import create_app

    doc = create_app(Settings(server={"runs_dir": str(tmp_path)})).openapi()
    ref = doc["paths"]["/api/status"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert ref["$ref"].endswith("/StatusResponse")
    assert "target_ground" in doc["components"]["schemas"]["StatusResponse"]["properties"]


def test_the_page_tests_scripted_mission_sends_the_real_shape() -> None:
    from tests.web.scripted_mission import ScriptedMission

    m = ScriptedMission(Settings())
    StatusResponse.model_validate(m.snapshot())  # idle
    m._target_since = 0.0  # long ago: tracking (or lost without boxes)
    StatusResponse.model_validate(m.snapshot())
