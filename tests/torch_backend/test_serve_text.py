"""A text query through `tar-gcs serve` (real uvicorn, real tar-sim, the model process) with a CLIP checkpoint
for which nothing is the named object: the page's query reaches CLIP and the operator is told why nothing
was found. (Random weights: a found object is checked in-process, test_backend.py.)"""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from tests.sim_process import GcsProcess, SimProcess
from tests.torch_backend.tiny import make_clip

pytestmark = [pytest.mark.slow, pytest.mark.models]
TOKEN = "text-e2e-token"


def test_a_text_query_through_the_server_says_why_nothing_was_found(tmp_path: Path) -> None:
    clip = make_clip(tmp_path / "clip", logit_scale=-30.0)
    with SimProcess("apriltag_sine") as sim:
        config = sim.gcs_config(tmp_path, models={"clip_dir": str(clip)})
        with GcsProcess(config, TOKEN) as gcs:
            end = time.monotonic() + 90
            while True:
                s = httpx.get(gcs.url + "/api/status", timeout=5).json()
                if s["track"]["models_ready"] and s["stream"]["width"]:
                    break
                assert time.monotonic() < end, f"models or video never ready: {s['track']}, {s['stream']}"
                time.sleep(0.2)
            r = httpx.post(
                gcs.url + "/api/target/text", headers=gcs.headers, json={"text": "  the tag "}, timeout=10
            )
            assert r.status_code == 200, r.text
            end = time.monotonic() + 90
            while True:
                track = httpx.get(gcs.url + "/api/status", timeout=5).json()["track"]
                if track["error"]:
                    break
                assert time.monotonic() < end, f"no answer to the text query: {track}"
                time.sleep(0.2)
            assert "looks like 'the tag'" in track["error"]
            assert "probability 0.11 < 0.50" in track["error"]
            assert track["state"] == "idle"
            assert track["box"] is None
