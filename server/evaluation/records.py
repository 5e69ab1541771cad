"""Run records: one folder per run, written incrementally, readable by pandas (CSV + JSON lines).

Layout of a run folder:
    meta.json        scenario, modality, settings, versions, start time (written at start)
    telemetry.csv    t, n, e, d, vn, ve, vd, yaw_deg, armed, in_air, flight_mode, battery_pct
    truth.csv        t, frame, drone_n, drone_e, drone_d, drone_yaw_deg, target_n, target_e, target_d,
                     visible, box_x0, box_y0, box_x1, box_y1, distractors   (sim truth stream or imported
                     mocap; distractors: JSON [[id, x0, y0, x1, y1], ...] of the distractors in the image,
                     XYXY pixels, blank when the scenario has none: see distractor_cell)
    track.csv        t, frame, state, score, x0, y0, x1, y1, track_ms, gn, ge, gvn, gve, g_sigma (the target's
                     ground estimate, NED m and m/s from home, 1-sigma m; blank where the frame did not
                     update it: server.target_ground)
    commands.csv     t, forward_m_s, right_m_s, down_m_s, yawspeed_deg_s, reason
    events.jsonl     {"t": ..., "kind": "loss|redetection|stop|engage|...", ...}
    summary.json     written at the end (absent when the run was interrupted)

`t` is seconds on the GCS's wall clock (time.time()), the one clock every stream is stamped with.
Rows are buffered and flushed at least every `flush_s` (default 0.5 s), so a crash loses at most the last
second. A reader tolerates a truncated last line.

Imported mocap for real flights: a CSV with the truth.csv columns `t, drone_n, drone_e, drone_d,
target_n, target_e, target_d` (metres, NED, seconds; other columns optional) copied as truth.csv.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STREAMS: dict[str, tuple[str, ...]] = {
    "telemetry": (
        "t",
        "n",
        "e",
        "d",
        "vn",
        "ve",
        "vd",
        "yaw_deg",
        "armed",
        "in_air",
        "flight_mode",
        "battery_pct",
    ),
    "truth": (
        "t",
        "frame",
        "drone_n",
        "drone_e",
        "drone_d",
        "drone_yaw_deg",
        "target_n",
        "target_e",
        "target_d",
        "visible",
        "box_x0",
        "box_y0",
        "box_x1",
        "box_y1",
        "distractors",
    ),
    "track": (
        "t",
        "frame",
        "state",
        "score",
        "x0",
        "y0",
        "x1",
        "y1",
        "track_ms",
        "gn",
        "ge",
        "gvn",
        "gve",
        "g_sigma",
    ),
    "commands": ("t", "forward_m_s", "right_m_s", "down_m_s", "yawspeed_deg_s", "reason"),
}
RUN_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")


def distractor_cell(distractors: list[dict[str, Any]] | None) -> str:
    """A truth record's `distractors` ({id, box} each, box XYXY px or None) as truth.csv's cell: compact JSON
    [[id, x0, y0, x1, y1], ...] of those with a box; "" when there are none in the image."""
    rows = [[d["id"], *d["box"]] for d in distractors or [] if d.get("box") is not None]
    return json.dumps(rows, separators=(",", ":")) if rows else ""


def parse_distractor_cell(cell: Any) -> dict[int, tuple[float, float, float, float]]:
    """truth.csv's distractors cell back to {id: (x0, y0, x1, y1) px}; {} for a blank, NaN or bad cell."""
    if not isinstance(cell, str) or not cell.strip():
        return {}
    try:
        rows = json.loads(cell)
        return {int(r[0]): (float(r[1]), float(r[2]), float(r[3]), float(r[4])) for r in rows}
    except (ValueError, TypeError, IndexError):
        return {}


def new_run_id(prefix: str = "run") -> str:
    """A sortable, filesystem-safe run id: run-20260101-120000-123."""
    now = time.time()
    return f"{prefix}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime(now))}-{int(now * 1000) % 1000:03d}"


class RunRecorder:
    """Append-only writer of one run folder. Thread-safe; `record()` is cheap (buffered)."""

    def __init__(self, folder: str | Path, meta: dict[str, Any], *, flush_s: float = 0.5) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=False)
        self.flush_s = flush_s
        self._lock = threading.Lock()
        self._files: dict[str, io.TextIOWrapper] = {}
        self._writers: dict[str, Any] = {}
        self._last_flush = time.monotonic()
        self.closed = False
        meta = {"id": self.folder.name, "started": time.time(), **meta}
        _atomic_write_json(self.folder / "meta.json", meta)
        for name, cols in STREAMS.items():
            f = open(self.folder / f"{name}.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            self._files[name], self._writers[name] = f, w
        self._files["events"] = open(self.folder / "events.jsonl", "w", encoding="utf-8")  # noqa: SIM115

    def record(self, stream: str, row: dict[str, Any]) -> None:
        """Append one row to a stream (telemetry, truth, track, commands). Unknown keys are ignored."""
        with self._lock:
            if self.closed:
                return
            self._writers[stream].writerow({k: _cell(v) for k, v in row.items()})
            self._maybe_flush()

    def event(self, kind: str, **data: Any) -> None:
        """Append one event (loss, redetection, stop, engage ...) with the current time."""
        with self._lock:
            if self.closed:
                return
            rec = {"t": data.pop("t", time.time()), "kind": kind, **data}
            self._files["events"].write(json.dumps(rec, default=str) + "\n")
            self._maybe_flush()

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def close(self, summary: dict[str, Any] | None = None) -> None:
        """Flush and close every file; write summary.json when given. Idempotent."""
        with self._lock:
            if self.closed:
                return
            self._flush_locked()
            for f in self._files.values():
                f.close()
            self.closed = True
        if summary is not None:
            _atomic_write_json(self.folder / "summary.json", summary)

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_s:
            self._flush_locked()

    def _flush_locked(self) -> None:
        for f in self._files.values():
            if not f.closed:
                f.flush()
        self._last_flush = time.monotonic()


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else round(v, 5)
    if v is None:
        return ""
    return v


def _atomic_write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    tmp.replace(path)


@dataclass
class Run:
    """A run read back: each stream as a dict of column -> numpy array (numbers) or list (text)."""

    folder: Path
    meta: dict[str, Any]
    streams: dict[str, dict[str, Any]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None

    @property
    def id(self) -> str:
        return self.folder.name

    @property
    def complete(self) -> bool:
        return self.summary is not None


def read_csv_stream(path: Path) -> dict[str, Any]:
    """Read one stream CSV into columns; numeric columns become float arrays (blank -> NaN).

    A truncated last line (crash mid-write) is dropped.
    """
    if not path.exists():
        return {}
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.reader(lines))
    if not rows:
        return {}
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    cols: dict[str, Any] = {}
    for i, name in enumerate(header):
        raw = [r[i] for r in body]
        try:
            cols[name] = np.array([float(x) if x != "" else np.nan for x in raw], dtype=np.float64)
        except ValueError:
            cols[name] = raw
    return cols


def load_run(folder: str | Path) -> Run:
    """Read a run folder (complete or interrupted). Raises FileNotFoundError when meta.json is missing."""
    folder = Path(folder)
    meta = json.loads((folder / "meta.json").read_text())
    run = Run(folder=folder, meta=meta)
    for name in STREAMS:
        run.streams[name] = read_csv_stream(folder / f"{name}.csv")
    events_path = folder / "events.jsonl"
    if events_path.exists():
        for line in events_path.read_text().splitlines():
            try:
                run.events.append(json.loads(line))
            except json.JSONDecodeError:
                break  # truncated last line
    summary_path = folder / "summary.json"
    if summary_path.exists():
        run.summary = json.loads(summary_path.read_text())
    return run


def list_runs(root: str | Path) -> list[dict[str, Any]]:
    """Every run under root, newest first: id, started, duration_s, complete, and summary numbers."""
    root = Path(root)
    out = []
    for meta_path in sorted(root.glob("*/meta.json"), reverse=True):
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        summary_path = meta_path.parent / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        out.append(
            {
                "id": meta_path.parent.name,
                "started": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(meta.get("started", 0))),
                "duration_s": summary.get("duration_s"),
                "complete": bool(summary),
                "mean_dtw_m": summary.get("mean_dtw_m"),
                "redetections": summary.get("redetections"),
                "scenario": meta.get("scenario"),
            }
        )
    return out


def import_mocap_csv(src: str | Path, folder: str | Path) -> int:
    """Copy a real flight's mocap CSV (truth.csv columns, see module doc) into a run folder as truth.csv.

    Returns the number of rows. Raises ValueError naming a missing required column.
    """
    cols = read_csv_stream(Path(src))
    required = ("t", "drone_n", "drone_e", "drone_d", "target_n", "target_e", "target_d")
    missing = [c for c in required if c not in cols]
    if missing:
        raise ValueError(f"mocap CSV {src} lacks columns {missing} (needs {list(required)})")
    n = len(cols["t"])
    with open(Path(folder) / "truth.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=STREAMS["truth"], extrasaction="ignore")
        w.writeheader()
        for i in range(n):
            w.writerow(
                {k: _cell(float(cols[k][i])) for k in STREAMS["truth"] if k in cols and k != "distractors"}
            )
    return n
