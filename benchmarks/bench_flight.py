"""Flight-stack benchmarks against the simulated vehicle over real MAVSDK/UDP; prints markdown tables.

1. Setpoint stream as received by the simulator (session at 25 Hz; MAVSDK's 20 Hz resend fills gaps).
2. STOP -> Hold latency, as reported by telemetry and as seen by the simulator.
3. Oracle follow (truth box of a circling target) horizontal tracking error per servo / filter.
4. The servo filter presets: step delay vs white-noise gain (why the default is milder than the paper's).

Run: .venv/bin/python benchmarks/bench_flight.py
"""

from __future__ import annotations

import asyncio
import itertools
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.flight.filters import FILTER_PRESETS, butterworth_lowpass, characterize
from server.flight.offboard import OffboardSession
from server.flight.servo import Servo
from server.flight.types import VelocityCommand
from tests.flight.conftest import Flight, start_flight, stop_flight
from tests.flight.oracle import oracle_follow


def engage(flight: Flight) -> OffboardSession:
    flight.airborne()
    session = OffboardSession(flight.vehicle)
    flight.run(session.engage())
    flight.wait_for(lambda t: t.flight_mode == "OFFBOARD", 3.0, "OFFBOARD")
    return session


async def feed(session: OffboardSession, duration_s: float) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        session.submit(VelocityCommand(right_m_s=0.3), stamp=time.monotonic())
        await asyncio.sleep(1 / 30)


def bench_stream(flight: Flight, duration_s: float = 5.0) -> list[str]:
    session = engage(flight)
    t0 = flight.sim.now()
    flight.run(feed(session, duration_s))
    t1 = flight.sim.now()
    flight.run(session.stop())
    times = [sp.t for sp in flight.sim.setpoints if t0 + 0.5 <= sp.t <= t1]
    gaps_ms = sorted(1000 * (b - a) for a, b in itertools.pairwise(times))
    rate = (len(times) - 1) / (times[-1] - times[0])
    p99 = gaps_ms[int(0.99 * (len(gaps_ms) - 1))]
    return [
        "| setpoints received by the sim | rate Hz | mean gap ms | gap std ms | p99 gap ms | max gap ms |",
        "|---|---|---|---|---|---|",
        f"| session at 25 Hz (MAVSDK resends only in gaps) | {rate:.1f} | {statistics.mean(gaps_ms):.1f} | "
        f"{statistics.pstdev(gaps_ms):.1f} | {p99:.1f} | {gaps_ms[-1]:.1f} |",
    ]


async def _stop_latency(flight: Flight, session: OffboardSession) -> tuple[float, float]:
    t0 = time.monotonic()
    await session.stop()
    seen_sim = seen_tel = math.nan
    while time.monotonic() - t0 < 5.0 and (math.isnan(seen_sim) or math.isnan(seen_tel)):
        if math.isnan(seen_sim) and flight.sim.state().mode == "HOLD":
            seen_sim = time.monotonic() - t0
        if math.isnan(seen_tel) and flight.vehicle.telemetry().flight_mode == "HOLD":
            seen_tel = time.monotonic() - t0
        await asyncio.sleep(0.005)
    return seen_sim, seen_tel


def bench_stop(flight: Flight, trials: int = 3) -> list[str]:
    sims, tels = [], []
    for _ in range(trials):
        session = engage(flight)
        flight.run(feed(session, 1.0))
        s, t = flight.run(_stop_latency(flight, session))
        sims.append(s)
        tels.append(t)
    return [
        "| STOP -> Hold | trials | mean ms | max ms |",
        "|---|---|---|---|",
        f"| seen by the sim | {trials} | {1000 * statistics.mean(sims):.0f} | {1000 * max(sims):.0f} |",
        f"| seen in telemetry (1 Hz heartbeat) | {trials} | {1000 * statistics.mean(tels):.0f} | "
        f"{1000 * max(tels):.0f} |",
    ]


def bench_follow(flight: Flight, duration_s: float = 12.0) -> list[str]:
    rows = [
        "| oracle follow (circle r=3 m, 0.6 m/s, alt 3 m, box jitter 3 px) | mean err m | p95 err m "
        "| max err m | in view % | mean cmd change per frame m/s |",
        "|---|---|---|---|---|---|",
    ]
    for name, servo in (
        ("P, default filter", Servo(filter_preset="default")),
        ("P, paper filter (6th order 0.5 Hz)", Servo(filter_preset="paper")),
        ("P, no filter", Servo(filter_preset="none")),
        ("PID, default filter", Servo(mode="PID", filter_preset="default")),
    ):
        session = engage(flight)
        trace = flight.run(
            oracle_follow(flight.sim, session, servo, duration_s, box_noise_px=3.0), duration_s + 20
        )
        flight.run(session.stop())
        errs = sorted(e for t, e, _, _ in trace if t > 2.0)
        view = 100.0 * sum(v for _, _, v, _ in trace) / len(trace)
        jerk = statistics.mean(c for t, _, _, c in trace if t > 2.0)
        rows.append(
            f"| {name} | {statistics.mean(errs):.2f} | {errs[int(0.95 * (len(errs) - 1))]:.2f} | "
            f"{errs[-1]:.2f} | {view:.0f} | {jerk:.3f} |"
        )
    return rows


def bench_filters() -> list[str]:
    rows = ["| servo filter | design | step delay to 50 % s | noise std gain |", "|---|---|---|---|"]
    for name, (order, cutoff, fixed_fs) in FILTER_PRESETS.items():
        fs = fixed_fs or 30.0
        delay, noise = characterize(*butterworth_lowpass(order, cutoff, fs), fs)
        rows.append(f"| {name} | order {order}, {cutoff:g} Hz at {fs:g} Hz | {delay:.2f} | {noise:.2f} |")
    return rows


def main() -> int:
    flight = start_flight()
    try:
        tables = [bench_filters(), bench_stream(flight), bench_stop(flight), bench_follow(flight)]
    finally:
        stop_flight(flight)
    print("\n\n".join("\n".join(t) for t in tables))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
