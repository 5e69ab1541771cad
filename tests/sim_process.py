"""`tar-sim` and `tar-gcs serve` as real processes on free ports (tests and benchmarks drive them).

    with SimProcess("apriltag_sine") as sim:       # RTSP, MAVLink udpout and truth UDP on free ports
        settings = sim.gcs_settings(tmp_path)       # the GCS's Settings pointing at it
        ...
        sim.stop(); sim.start()                     # same ports again: a link / stream drop and its return

    with GcsProcess(sim.gcs_config(tmp_path), token="t") as gcs:   # uvicorn on a free port
        httpx.get(gcs.url + "/api/status")

The vehicle takes off faster than PX4's defaults (FAST_PARAMS) so that each test spends seconds, not tens
of seconds, in the air. The scenario is copied to a temporary YAML with those params on top.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from server.experiments.sim_process import SimProcess as SharedSim
from server.experiments.sim_process import end_process, free_tcp_port
from server.settings import Settings
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
FAST_PARAMS = {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 2.0, "MPC_Z_V_AUTO_DN": 2.0, "COM_DISARM_LAND": 0.5}


def _collect(stream: Any, into: list[str]) -> None:
    """Append each line of a child's text stream to `into` until it closes."""
    for line in stream:
        into.append(line.rstrip("\n"))


class GcsProcessError(RuntimeError):
    """tar-gcs serve did not come up (its output's tail is in the message)."""


def fast_scenario(
    name: str, folder: Path, params: dict[str, float] | None = None, overrides: dict[str, Any] | None = None
) -> Path:
    """Write scenario `name` with FAST_PARAMS (+ params) and `overrides` (deep-merged) as a YAML in `folder`.

    Example: overrides={"target": {"motion": {"speed_m_s": 0.2}}} slows the target. Returns the path.
    """
    spec = _merge(load_scenario(name).model_dump(mode="json"), overrides or {})
    vehicle = spec.setdefault("vehicle", {})
    vehicle["params"] = {**vehicle.get("params", {}), **FAST_PARAMS, **(params or {})}
    path = folder / f"{name}_fast.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class SimProcess:
    """One `tar-sim` on ports chosen once (server.experiments.sim_process.SimProcess, the shared starter),
    running the scenario with FAST_PARAMS; `start()` may be called again after `stop()` or `kill()`.

    Args:
        scenario: a scenario name (configs/scenarios/) or YAML path.
        fps: frame and truth rate, Hz.
        params: extra PX4 params for the vehicle.
        overrides: scenario values to change (see fast_scenario).
        truth_file: also write every truth record there (tar-sim --truth: JSONL, flushed per line), for a
            test that needs the truth of one past frame, not only the newest record.
        frames_log: write when each frame left tar-sim's encoder there (tar-sim --frames-log: JSONL).
    """

    def __init__(
        self,
        scenario: str = "apriltag_sine",
        *,
        fps: float = 30.0,
        params: dict[str, float] | None = None,
        overrides: dict[str, Any] | None = None,
        truth_file: Path | None = None,
        frames_log: Path | None = None,
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="tar-sim-")
        self.scenario_path = fast_scenario(scenario, Path(self._tmp.name), params, overrides)
        self.child = SharedSim(str(self.scenario_path), fps=fps, truth_path=truth_file, frames_log=frames_log)

    @property
    def rtsp_url(self) -> str:
        return self.child.endpoints.video_url

    @property
    def mavlink_url(self) -> str:
        """The GCS's MAVSDK URL (it listens; the simulator sends)."""
        return self.child.endpoints.mavlink_url

    @property
    def truth_url(self) -> str:
        return self.child.endpoints.truth_url

    @property
    def truth_file(self) -> Path | None:
        return self.child.truth_path

    @property
    def frames_log(self) -> Path | None:
        return self.child.frames_log

    @property
    def proc(self) -> subprocess.Popen[str] | None:
        return self.child.proc

    @property
    def running(self) -> bool:
        return self.child.running

    def start(self, timeout_s: float = 30.0) -> SimProcess:
        """Start tar-sim and wait until every part is up. Raises SimStartError."""
        self.child.start(timeout_s)
        return self

    def stderr_tail(self, lines: int = 8) -> str:
        return self.child.last_words(lines)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait, then SIGKILL; returns the exit code (None if it was not running)."""
        return self.child.stop(timeout_s)

    def kill(self) -> None:
        """SIGKILL: the abrupt loss of video, link and truth at once."""
        self.child.kill()

    def gcs_settings(self, runs_dir: Path, **sections: dict[str, Any]) -> Settings:
        """Settings for a GCS talking to this simulator (takeoff 6 m; sections override, e.g. flight={})."""
        base: dict[str, Any] = {
            "connection": {"video_url": self.rtsp_url, "mavlink_url": self.mavlink_url,
                           "truth_url": self.truth_url, "connect_timeout_s": 5.0},
            "server": {"runs_dir": str(runs_dir), "viser_port": free_tcp_port()},
            "flight": {"takeoff_alt_m": 6.0, "link_timeout_s": 1.5},
        }  # fmt: skip
        for name, values in sections.items():
            base[name] = {**base.get(name, {}), **values}
        return Settings(**base)

    def gcs_config(self, folder: Path, **sections: dict[str, Any]) -> Path:
        """The same settings as a YAML file for `tar-gcs serve --config` (returns its path)."""
        data = self.gcs_settings(folder / "runs", **sections).model_dump(mode="json", exclude_none=True)
        path = folder / "gcs.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    def close(self) -> None:
        self.child.close()
        self._tmp.cleanup()

    def __enter__(self) -> SimProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class GcsProcess:
    """`tar-gcs serve --config PATH --port FREE` with env TAR_GCS_TOKEN; waits until /api/status answers.

    Args:
        config: the settings YAML (SimProcess.gcs_config).
        token: the operator token (env TAR_GCS_TOKEN).
    """

    def __init__(self, config: Path, token: str) -> None:
        self.config, self.token = config, token
        self.port = free_tcp_port()
        self.proc: subprocess.Popen[str] | None = None
        self.output: list[str] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def ws_protocols(self) -> list[str]:
        """The WebSocket subprotocols that carry the token (server.api.deps.ws_accept)."""
        return ["tar-gcs", "tar-token." + self.token.encode().hex()]

    def start(self, timeout_s: float = 60.0) -> GcsProcess:
        """Start the server; raise GcsProcessError (with its output) when /api/status does not answer."""
        import httpx

        cmd = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())", "serve",
               "--config", str(self.config), "--port", str(self.port)]  # fmt: skip
        env = {**os.environ, "TAR_GCS_TOKEN": self.token, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        threading.Thread(target=_collect, args=(self.proc.stdout, self.output), daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            try:
                if httpx.get(self.url + "/api/status", timeout=2.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        tail = " | ".join(self.output[-10:])
        self.stop()
        raise GcsProcessError(f"tar-gcs serve did not answer on {self.url}: {tail}")

    def stop(self, timeout_s: float = 20.0) -> int | None:
        """SIGINT (uvicorn's graceful shutdown: the lifespan stops the mission), then SIGKILL."""
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        return end_process(proc, signal.SIGINT, timeout_s)

    def __enter__(self) -> GcsProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
