"""Helpers for the end-to-end browser test and bench_page_query: a /api/status sampler, IoU, frame -> CSS
pixels, the page (its 3D view run, a box drawn on the picture it shows).

The sampler polls `GET /api/status` of a real `tar-gcs serve` in a thread and keeps one compact row per
answer, so a failing step can say what the tracker and the vehicle did over time (track box vs truth box
IoU, score, state, drone-target distance) and the whole timeline can be saved next to the screenshots.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import expect

from server.pipeline.track import iou as box_iou
from server.pipeline.types import Box

CANVAS_RECT_JS = """() => {
  const c = document.querySelector('[data-testid="video"]');
  const r = c.getBoundingClientRect();
  return {x: r.left, y: r.top, w: r.width, h: r.height,
          fw: +c.dataset.frameWidth, fh: +c.dataset.frameHeight};
}"""


def iou(a: list[float] | None, b: list[float] | None) -> float | None:
    """Intersection over union of two XYXY pixel boxes; None when either is missing."""
    return box_iou(Box(*a), Box(*b)) if a and b else None


def frame_to_css(rect: dict[str, float], x: float, y: float) -> tuple[float, float]:
    """Frame pixel (x right, y down) -> page CSS pixel, through the canvas's bounding rect and frame size.

    Args:
        rect: CANVAS_RECT_JS's result: CSS box {x, y, w, h} and frame size {fw, fh} (data-frame-*).
    """
    return rect["x"] + x * rect["w"] / rect["fw"], rect["y"] + y * rect["h"] / rect["fh"]


class TruthLog:
    """tar-sim's --truth JSONL file, read as it grows (only the lines added since the last call are parsed:
    a poll several times a second stays cheap on a busy machine; a file rewritten by a restarted tar-sim
    is read again from its start when it is found shorter than what was read).

    `at(wall_s)`: the newest record rendered at or before `wall_s` (UNIX time, s): for a frame the GCS
    received at that time, the pairing the evaluation uses for box IoU (the frame itself was rendered
    earlier by the stream's latency: a few pixels of a moving target). None when there is no such record.
    A record without `stamp` and a line not yet complete are skipped.
    """

    def __init__(self, path: Path, stamp: str = "stamp") -> None:
        self.path, self.stamp = path, stamp  # stamp: the records' time key ("sent" in a --frames-log)
        self._offset = 0
        self._stamps: list[float] = []
        self._records: list[dict[str, Any]] = []

    def at(self, wall_s: float) -> dict[str, Any] | None:
        self._read_new()
        i = bisect.bisect_right(self._stamps, wall_s)
        return self._records[i - 1] if i else None

    def count_between(self, after_s: float, until_s: float) -> int:
        """How many records are stamped in (after_s, until_s]: frames tar-sim rendered (truth) or sent
        (a frames log)."""
        self._read_new()
        return bisect.bisect_right(self._stamps, until_s) - bisect.bisect_right(self._stamps, after_s)

    def _read_new(self) -> None:
        size = self.path.stat().st_size if self.path.exists() else 0
        if size < self._offset:  # rewritten from its start
            self._offset, self._stamps, self._records = 0, [], []
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            data = f.read()
        whole = data.rfind(b"\n") + 1
        for line in data[:whole].splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get(self.stamp), (int, float)):
                self._stamps.append(float(rec[self.stamp]))
                self._records.append(rec)
        self._offset += whole


SOURCE_TO_SETPOINT_S = 0.1
"""A frame that left tar-sim's encoder reaches the setpoint stream within this (s) when the GCS keeps up:
RTSP glass-to-glass 38 ms (p95 43, encoding included), frame receive -> vision output 13 ms (p95 21) in
docs/benchmarks.md, and more than a frame period (33 ms) of margin."""


def watchdog_age(msg: str) -> float | None:
    """The data age in a watchdog message ("target data 0.35 s old: ..."), s; None where it names none."""
    try:
        return float(msg.split("target data ")[1].split(" s old")[0])
    except (IndexError, ValueError):
        return None


def watchdog_causes(
    events: list[tuple[float, str]], sent: TruthLog, no_bytes: Callable[[float, float], bool] | None = None
) -> tuple[list[str], list[str]]:
    """Split offboard watchdog events into (the camera's, the GCS's).

    `sent`: tar-sim's --frames-log (when each frame left its encoder). An event at GCS wall time T on
    target data A s old ("target data A s old: ...") is the camera's when nothing newer than the data's
    frame could have reached the setpoint stream by T: tar-sim sent no frame in W = (T - A, T -
    SOURCE_TO_SETPOINT_S], or `no_bytes(*W)` says no newer frame reached the GCS's reader in W (what
    left the encoder still had tar-sim's RTSP server to pass; SchedWatch.frame_reader_idle). On this
    shared machine tar-sim renders, encodes and serves beside the GCS and the browser, where a drone's
    camera has its own hardware. Otherwise the GCS had a newer frame in time and did not turn it into
    target data: the GCS's reader, vision or flight loop was late.
    """
    camera, gcs = [], []
    for at, msg in events:
        age = watchdog_age(msg)
        if age is None:
            gcs.append(msg)  # not a stale-data event: never excused
            continue
        t0, t1 = at - age, at - SOURCE_TO_SETPOINT_S
        late = sent.count_between(t0, t1) == 0 or (no_bytes is not None and no_bytes(t0, t1))
        (camera if late else gcs).append(msg)
    return camera, gcs


@dataclass
class Sample:
    """One /api/status answer, reduced. Distances in metres (NED, horizontal), boxes XYXY frame pixels."""

    t: float
    link: bool
    mode: str | None
    alt_m: float | None
    track: str
    phase: str | None
    score: float | None
    box: list[float] | None
    truth_box: list[float] | None
    visible: bool | None
    iou: float | None
    dist_m: float | None
    target_ne: list[float] | None
    drone_ne: list[float] | None
    engaged: bool
    offboard_reason: str | None
    stream_fps: float
    frame_age_ms: float
    cmd_m_s: list[float]

    @classmethod
    def from_status(cls, s: dict[str, Any], t0: float) -> Sample:
        v, tr, tru, ob = s["vehicle"], s["track"], s.get("truth") or {}, s["offboard"]
        drone, target = tru.get("drone"), tru.get("target")
        dist = math.hypot(drone[0] - target[0], drone[1] - target[1]) if drone and target else None
        return cls(
            t=round(time.monotonic() - t0, 2), link=bool(v["connected"]), mode=v["flight_mode"],
            alt_m=v.get("relative_alt_m"), track=tr["state"], phase=tr.get("phase"), score=tr["score"],
            box=tr["box"],
            truth_box=tru.get("target_box"), visible=tru.get("visible"),
            iou=iou(tr["box"], tru.get("target_box")),
            dist_m=dist, target_ne=target[:2] if target else None,
            drone_ne=drone[:2] if drone else None, engaged=bool(ob["engaged"]),
            offboard_reason=ob.get("reason"), stream_fps=float(s["stream"]["fps"] or 0.0),
            frame_age_ms=float(s["stream"]["latency_ms"] or 0.0),
            cmd_m_s=[round(ob["command"]["forward_m_s"], 2), round(ob["command"]["right_m_s"], 2)],
        )  # fmt: skip

    def brief(self) -> str:
        r = lambda x: None if x is None else round(x, 2)  # noqa: E731
        return (
            f"t={self.t} {self.track}/{self.phase} score={r(self.score)} iou={r(self.iou)} "
            f"vis={self.visible} "
            f"dist={r(self.dist_m)} mode={self.mode} engaged={self.engaged} ({self.offboard_reason}) "
            f"cmd={self.cmd_m_s} fps={self.stream_fps:.0f} age={self.frame_age_ms:.0f}ms"
        )


class StatusSampler:
    """Polls GET {url}/api/status at `hz` in a thread; `rows` grows until stop()."""

    def __init__(self, url: str, hz: float = 5.0) -> None:
        self.url, self.period = url, 1.0 / hz
        self.rows: list[Sample] = []
        self.latest: dict[str, Any] | None = None
        self.events: dict[tuple[float, str, str], float] = {}  # (GCS t, kind, message) -> sampler time
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=5.0) as client:
            while not self._stop.wait(self.period):
                try:
                    s = client.get(self.url + "/api/status").json()
                except (httpx.HTTPError, ValueError):
                    continue
                self.latest = s
                self.rows.append(Sample.from_status(s, self.t0))
                for ev in s.get("events") or []:
                    self.events.setdefault((ev["t"], ev["kind"], ev["message"]), self.now())

    def events_since(self, t: float, kind: str) -> list[str]:
        """Messages of the GCS events of `kind` first seen at sampler time >= t."""
        return [msg for (_, k, msg), seen in sorted(self.events.items()) if k == kind and seen >= t]

    def timed_events_since(self, t: float, kind: str) -> list[tuple[float, str]]:
        """(GCS wall time s, message) of the events of `kind` first seen at sampler time >= t."""
        return [(at, msg) for (at, k, msg), seen in sorted(self.events.items()) if k == kind and seen >= t]

    def since(self, t: float) -> list[Sample]:
        return [r for r in self.rows if r.t >= t]

    def now(self) -> float:
        return round(time.monotonic() - self.t0, 2)

    def wait(self, pred: Any, timeout_s: float, what: str) -> Sample:
        """The first new row with pred(row) true; AssertionError with the recent timeline after timeout_s."""
        start = self.now()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hit = next((r for r in self.since(start) if pred(r)), None)
            if hit is not None:
                return hit
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}:\n{self.tail()}")

    def tail(self, n: int = 15) -> str:
        return "\n".join(r.brief() for r in self.rows[-n:])

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(json.dumps(asdict(r)) for r in self.rows) + "\n")

    def start(self) -> StatusSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


class CpuHog:
    """One busy-loop process per core at this process's priority (what a laptop's other programs do).

    A context manager; the processes are ended by their ids on exit.
    """

    def __init__(self, processes: int | None = None) -> None:
        self.n = processes or os.cpu_count() or 1
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> CpuHog:
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(5.0)


def run_3d_view(page: Any) -> None:
    """Run the viser view as an operator would (the page starts it paused where WebGL is software)."""
    gl = page.wait_for_function("window.tarStats.view3d", timeout=30_000).json_value()
    assert gl["available"], f"no 3D view on the page: {gl}"
    if not gl["running"]:
        page.get_by_test_id("viser-run").click()
    expect(page.get_by_test_id("viser")).to_be_visible()
    canvas = page.frame_locator('[data-testid="viser"]').locator("canvas").first
    expect(canvas).to_be_attached(timeout=30_000)


def wait_shown(page: Any, truth: TruthLog, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
    """The truth record of the frame the page shows, once pred(its target_box) holds (the page may lag the
    simulator by seconds on a busy machine: the status's newest truth is not what the operator sees).
    Raises AssertionError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    rec = None
    while time.monotonic() < deadline:
        shown = page.evaluate("() => window.tarStats.lastHeader")
        rec = truth.at(shown["capture_wall_ms"] / 1000.0) if shown else None
        if rec is not None and rec.get("visible") and pred(rec.get("target_box")):
            return rec
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what} in the picture shown: {rec}")


def draw_box(
    page: Any, truth: TruthLog, first: dict[str, Any] | None = None
) -> tuple[list[float], list[float], float]:
    """Drag a box around the target in the picture the page shows, as an operator does.

    The page holds its picture still from mouse-down to mouse-up and sends the held frame's index with
    the box. The corners are the truth box (frame pixels, converted to CSS pixels through the canvas's
    bounding rect) of the frame the page showed when the drag began: the first from the frame painted
    just before mouse-down (a frame or two older than the held one on an idle page: ~1 px of the tag's
    motion; `first`, the truth record of a frame shown a moment before, from wait_shown, when that frame's
    target is out of view: a lagging page can jump), the second from the held frame itself.

    Returns:
        (the box drawn, the held frame's truth box, the drag's duration in s), boxes XYXY frame pixels.
    """
    rect = page.evaluate(CANVAS_RECT_JS)
    assert (rect["fw"], rect["fh"]) == (640, 480)
    for _ in range(5):  # an operator's hand goes to the corner of the picture on screen as it changes
        shown = page.evaluate("() => window.tarStats.lastHeader")
        now = truth.at(shown["capture_wall_ms"] / 1000.0)
        if now is not None and now["target_box"]:  # the newest painted frame, else the caller's (wait_shown)
            first = now
        assert first is not None, f"no truth for the frame shown: {shown}"
        assert first["target_box"], f"the target is not in the frame shown: {first}"
        x0, y0 = first["target_box"][:2]
        page.mouse.move(*frame_to_css(rect, x0, y0))
        if page.evaluate("() => window.tarStats.lastHeader.frame") == shown["frame"]:
            break  # still the picture the corner was taken from: press now
    t0 = time.monotonic()
    page.mouse.down()
    held = page.evaluate("() => window.tarStats.held")
    assert held is not None, "the page did not hold its picture for the drag"
    rec = truth.at(held["capture_wall_ms"] / 1000.0)
    assert rec is not None, f"no truth for the held frame: {held}"
    assert rec["target_box"], f"the target is not in the held frame: {rec}"
    x1, y1 = rec["target_box"][2:]
    page.mouse.move(*frame_to_css(rect, x1, y1), steps=5)
    page.mouse.up()
    return [x0, y0, x1, y1], list(rec["target_box"]), time.monotonic() - t0
