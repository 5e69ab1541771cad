"""Benchmark the GCS while it follows: `tar-sim` + `tar-gcs serve` as real processes, on the real models.

    .venv/bin/python benchmarks/bench_gcs.py [--follow-s 10] [--stops 3]

Measures, and prints as a markdown table:
- server CPU while following (% of one core, psutil; the simulator's too, for scale);
- state WebSocket update rate (Hz) and the age of a snapshot when it reaches the client (ms);
- frame receive -> vision output (the snapshot's stream.latency_ms) and frame receive -> client over
  /ws/video (ms, median and p95);
- time from the STOP API call to Hold: the API answer, the vehicle's reported flight mode (telemetry, a 1 Hz
  heartbeat), and the simulated drone's horizontal speed below 0.2 m/s (truth stream).
The machine's load shows in every number: run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.sim_process import GcsProcess, SimProcess

TOKEN = "bench-gcs-token"
SLOW_TARGET = {"target": {"motion": {"speed_m_s": 0.2, "length_m": 3.0, "amplitude_m": 0.5}}}


class Bench:
    def __init__(self, gcs: GcsProcess) -> None:
        self.gcs = gcs
        self.http = httpx.Client(base_url=gcs.url, headers=gcs.headers, timeout=20.0)

    def status(self) -> dict[str, Any]:
        return self.http.get("/api/status").json()

    def wait(self, pred: Any, timeout_s: float, what: str, period_s: float = 0.05) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            s = self.status()
            if pred(s):
                return s
            time.sleep(period_s)
        raise SystemExit(f"bench_gcs: timed out waiting for {what}")

    def act(self, action: str) -> None:
        r = self.http.post(f"/api/flight/{action}")
        if r.status_code != 200:
            raise SystemExit(f"bench_gcs: {action} refused: {r.text}")

    def prepare(self) -> None:
        """Arm, take off, select the target from the truth box, wait until it is tracked."""
        self.wait(lambda s: s["vehicle"]["health_ok"] and s["stream"]["connected"], 60, "vehicle and video")
        self.act("arm")
        self.act("takeoff")
        self.wait(lambda s: s["vehicle"]["relative_alt_m"] > 5.5, 30, "takeoff")
        s = self.wait(
            lambda s: s["track"]["models_ready"] and (s["truth"] or {}).get("visible"), 120, "models"
        )
        self.http.post("/api/target/box", json={"box": s["truth"]["target_box"]}).raise_for_status()
        self.wait_steady_tracking()

    def wait_steady_tracking(self, hold_s: float = 1.0, timeout_s: float = 120.0) -> None:
        """Wait until the target has been tracked without a break for hold_s (as before an engage)."""
        since: list[float] = []

        def steady(s: dict[str, Any]) -> bool:
            if s["track"]["state"] != "tracking":
                since.clear()
                return False
            since.append(time.monotonic())
            return since[-1] - since[0] >= hold_s

        self.wait(steady, timeout_s, f"tracking held for {hold_s:g} s")


def _ws_collect(url: str, seconds: float, out: list[tuple[float, Any]]) -> None:
    protocols = ["tar-gcs", "tar-token." + TOKEN.encode().hex()]  # the token (server.api.deps.ws_accept)
    with connect(url, open_timeout=10, max_size=2**24, subprotocols=protocols) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = ws.recv(timeout=5)
            out.append((time.time(), msg))  # the arrival time, taken after recv() returned


def follow_window(b: Bench, sim: SimProcess, seconds: float) -> dict[str, Any]:
    """Engage, then sample CPU and both WebSockets for `seconds`."""
    b.wait_steady_tracking()
    b.act("engage")
    b.wait(lambda s: s["offboard"]["engaged"], 5, "engaged")
    states: list[tuple[float, Any]] = []
    frames: list[tuple[float, Any]] = []
    base = b.gcs.ws_url
    threads = [
        threading.Thread(target=_ws_collect, args=(f"{base}/ws/state", seconds, states)),
        threading.Thread(target=_ws_collect, args=(f"{base}/ws/video", seconds, frames)),
    ]
    gcs_p, sim_p = psutil.Process(b.gcs.proc.pid), psutil.Process(sim.proc.pid)  # type: ignore[union-attr]
    gcs_p.cpu_percent(), sim_p.cpu_percent()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    cpu = gcs_p.cpu_percent(), sim_p.cpu_percent()
    engaged = b.status()["offboard"]["engaged"]
    snaps = [(t, json.loads(m)) for t, m in states[1:]]
    heads = []
    for t, data in frames:
        (n,) = struct.unpack("<I", data[:4])
        heads.append((t, json.loads(data[4 : 4 + n])))
    return {
        "cpu": cpu,
        "engaged_at_end": engaged,
        "state_hz": (len(snaps) - 1) / (snaps[-1][0] - snaps[0][0]),
        "state_age_ms": [(t - s["t"]) * 1000.0 for t, s in snaps],
        "vision_ms": [s["stream"]["latency_ms"] for _, s in snaps],
        "video_ms": [t * 1000.0 - h["capture_wall_ms"] for t, h in heads],
        "video_fps": len(heads) / seconds,
    }


def stop_to_hold(b: Bench) -> tuple[float, float, float]:
    """(API answer, telemetry HOLD, sim drone < 0.2 m/s) seconds after the STOP call."""
    t0 = time.monotonic()
    b.act("hold")
    t_api = time.monotonic() - t0
    t_mode = t_slow = math.nan
    prev: tuple[float, np.ndarray] | None = None
    while time.monotonic() - t0 < 10.0 and (math.isnan(t_mode) or math.isnan(t_slow)):
        s, now = b.status(), time.monotonic()
        if math.isnan(t_mode) and s["vehicle"]["flight_mode"] == "HOLD":
            t_mode = now - t0
        p = np.array(s["truth"]["drone"][:2])
        if prev is not None and now - prev[0] > 0.15:
            speed = float(np.linalg.norm(p - prev[1]) / (now - prev[0]))
            if math.isnan(t_slow) and speed < 0.2:
                t_slow = now - t0
            prev = (now, p)
        elif prev is None:
            prev = (now, p)
        time.sleep(0.02)
    return t_api, t_mode, t_slow


def _ms(xs: list[float]) -> str:
    return f"{np.median(xs):.0f} / {np.percentile(xs, 95):.0f}" if xs else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--follow-s", type=float, default=10.0, help="seconds of following to sample")
    ap.add_argument("--stops", type=int, default=3, help="engage/STOP cycles for STOP -> Hold")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-gcs-") as tmp, SimProcess(overrides=SLOW_TARGET) as sim:
        cfg = sim.gcs_config(Path(tmp), flight={"hold_after_s": 8.0})
        with GcsProcess(cfg, TOKEN) as gcs:
            b = Bench(gcs)
            b.prepare()
            w = follow_window(b, sim, args.follow_s)
            stops = [stop_to_hold(b)]
            for _ in range(args.stops - 1):
                b.wait_steady_tracking()
                b.act("engage")
                time.sleep(2.0)
                stops.append(stop_to_hold(b))
    api, mode, slow = (np.array(x) for x in zip(*stops, strict=True))
    rows = [
        ("server CPU while following, % of one core", f"{w['cpu'][0]:.0f}"),
        ("simulator CPU (render + x264 + vehicle), % of one core", f"{w['cpu'][1]:.0f}"),
        ("state WebSocket rate, Hz", f"{w['state_hz']:.1f}"),
        ("snapshot age at the client, ms (median / p95)", _ms(w["state_age_ms"])),
        ("frame receive -> vision output, ms (median / p95)", _ms(w["vision_ms"])),
        ("frame receive -> client over /ws/video, ms (median / p95)", _ms(w["video_ms"])),
        ("video frames to the client, fps", f"{w['video_fps']:.1f}"),
        (f"STOP call -> API answer, s (mean of {len(stops)})", f"{np.nanmean(api):.2f}"),
        ("STOP call -> telemetry HOLD, s (1 Hz heartbeat)", f"{np.nanmean(mode):.2f}"),
        ("STOP call -> sim drone < 0.2 m/s, s", f"{np.nanmean(slow):.2f}"),
        ("still engaged after the follow window", str(w["engaged_at_end"])),
    ]
    print(f"\n## GCS while following ({args.follow_s:.0f} s, {psutil.cpu_count()} CPUs)\n")
    print("| measure | value |\n|---|---|")
    for name, value in rows:
        print(f"| {name} | {value} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
