"""The station's runs: one record per follow (engage -> disengage) in its own folder under `runs_dir`.

Opens a run's recorder (RunTracker.open), closes it (its whole-run DTW and summary.json on a worker thread,
never on the flight loop that streams setpoints), lists them and reads one back for the API and the 3D
view's replay. Trajectories: local NED, m.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.evaluation.records import RunRecorder, list_runs, load_run, new_run_id
from server.evaluation.score import follow_dtw
from server.mission_state import RunTracker

TRUTH_COLUMNS = ("t", "drone_n", "drone_e", "target_n", "target_e")
VERSIONED = ("tar-gcs", "mavsdk", "onnxruntime", "opencv-contrib-python-headless", "av")


def live_dtw(*args: Any) -> dict[str, float] | None:
    """DTW for the live GCS: the numpy backend, so no JIT compile ever stalls the vision thread."""
    return follow_dtw(*args, backend="numpy")


def versions() -> dict[str, str]:
    """The installed versions of the packages a run's numbers depend on (in each run's meta.json)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in VERSIONED:
        with contextlib.suppress(PackageNotFoundError):
            out[pkg] = version(pkg)
    return out


class Runs:
    """The run records of one station.

    Args:
        runs_dir: the folder that holds one folder per run.
        event: (kind, message) -> None, the station's event log.
    """

    def __init__(self, runs_dir: Path, event: Callable[[str, str], None]) -> None:
        self.runs_dir = Path(runs_dir)
        self.tracker = RunTracker()
        self._event = event
        self._closing: list[asyncio.Task[Any]] = []  # runs whose whole-run score is being computed

    def open(self, meta: dict[str, Any]) -> None:
        """Start recording a run (none when one is open already); `meta` goes into its meta.json."""
        if self.tracker.recorder is not None:
            return
        rid = new_run_id()
        self.tracker.open(RunRecorder(self.runs_dir / rid, {**meta, "versions": versions()}))
        self._event("run", f"recording {rid}")

    def close(self, reason: str) -> None:
        """End the open run at once (on an event loop); its score and summary.json follow on a worker
        thread (seconds for an hour's flight). Nothing when no run is open."""
        finish = self.tracker.detach(reason)
        if finish is None:
            return
        self._event("run", f"run closed ({reason})")
        self._closing = [t for t in self._closing if not t.done()]
        self._closing.append(asyncio.create_task(asyncio.to_thread(finish, live_dtw), name="run-summary"))

    async def closed(self) -> None:
        """Wait until every closed run's summary.json is written."""
        await asyncio.gather(*self._closing, return_exceptions=True)

    def list(self) -> list[dict[str, Any]]:
        return list_runs(self.runs_dir)

    def folder(self, run_id: str) -> Path:
        """The run's folder. Raises KeyError for an unknown id (or one that names a folder elsewhere)."""
        folder = self.runs_dir / run_id
        if not (folder / "meta.json").exists() or folder.parent != self.runs_dir:
            raise KeyError(run_id)
        return folder

    def get(self, run_id: str) -> dict[str, Any]:
        """A run for the API: meta, summary, its last 500 events and its truth columns."""
        run = load_run(self.folder(run_id))
        truth = run.streams.get("truth", {})
        return {
            "id": run.id,
            "meta": run.meta,
            "summary": run.summary,
            "events": run.events[-500:],
            "truth": {k: truth[k].tolist() for k in TRUTH_COLUMNS if k in truth},
        }

    def trajectories(self, run_id: str) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The run's drone (N, 3) and target (N, 3) NED paths: the truth's, else the drone's telemetry
        with no target; None when the run holds neither. Raises KeyError for an unknown id."""
        run = load_run(self.folder(run_id))
        truth, tel = run.streams.get("truth", {}), run.streams.get("telemetry", {})
        if truth.get("t") is not None and len(truth["t"]):
            drone = np.stack([truth["drone_n"], truth["drone_e"], truth["drone_d"]], axis=1)
            return drone, np.stack([truth["target_n"], truth["target_e"], truth["target_d"]], axis=1)
        if tel.get("t") is not None and len(tel["t"]):
            return np.stack([tel["n"], tel["e"], tel["d"]], axis=1), None
        return None
