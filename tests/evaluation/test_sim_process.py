"""The shared tar-sim starter (server.experiments.sim_process): its endpoints, the lens it reads from
tar-sim's start-up lines, and a start that fails."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.experiments.errors import EvalError
from server.experiments.sim_process import SimProcess, SimStartError


def test_the_endpoints_carry_the_lens_tar_sim_announced() -> None:
    sim = SimProcess("apriltag_sine")
    assert sim.endpoints.hfov_deg is None  # not started: nothing announced yet
    sim.lines = ["tar-sim: scenario x: y", "lens: hfov_deg=90 tilt_deg=-60 size=800x600", "truth: off"]
    ep = sim.endpoints
    assert (ep.hfov_deg, ep.camera_pitch_deg) == (90.0, -60.0)
    assert ep.video_url == f"rtsp://127.0.0.1:{sim.rtsp_port}/live"
    assert ep.mavlink_url == f"udpin://127.0.0.1:{sim.mavlink_port}"


@pytest.mark.slow
def test_a_scenario_tar_sim_refuses_is_a_start_error_with_its_words(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("target: {kind: [unclosed")
    with SimProcess(str(bad), log_path=tmp_path / "sim.log") as sim, pytest.raises(SimStartError) as err:
        sim.start(timeout_s=30.0)
    assert isinstance(err.value, EvalError)  # the eval's and fly's error handling takes it
    assert "exited with 2" in str(err.value)
    assert "cannot read scenario" in str(err.value)  # tar-sim's own line, not a generic one
    assert not sim.running
    assert "cannot read scenario" in (tmp_path / "sim.log").read_text()
