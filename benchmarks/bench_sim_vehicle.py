"""The simulated PX4 vehicle: physics cost and real-time keeping, telemetry rates, command latency.

A SimVehicle on a free UDP port and a raw pymavlink client on loopback:
- dynamics.step cost (pure, one core) and the physics thread's lag behind the wall clock;
- telemetry rates the client receives per message (default stream rates);
- COMMAND_ACK round trip (MAV_CMD_REQUEST_MESSAGE) and the time from the last offboard setpoint to the
  Hold failsafe (PX4's COM_OF_LOSS_T = 1 s).

Prints a markdown table. Usage: python benchmarks/bench_sim_vehicle.py [--seconds S]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink import mavutil

from mavudp.link import free_udp_port
from sim.dynamics import BodyState, Limits, Target, step
from sim.vehicle import SimVehicle

MAV = mavutil.mavlink
RATE_MESSAGES = ("HEARTBEAT", "SYS_STATUS", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT")


def step_cost_us(n: int = 20000) -> float:
    state, target, limits = BodyState(position_ned_m=(0, 0, -5), on_ground=False), Target((1, 0, 0)), Limits()
    start = time.perf_counter()
    for _ in range(n):
        state = step(state, target, limits, 0.01)
    return (time.perf_counter() - start) / n * 1e6


def telemetry_rates(conn: mavutil.mavfile, seconds: float) -> Counter[str]:
    counts: Counter[str] = Counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is not None:
            counts[msg.get_type()] += 1
    return counts


def ack_latencies_ms(conn: mavutil.mavfile, n: int = 30) -> list[float]:
    out = []
    for _ in range(n):
        start = time.perf_counter()
        conn.mav.command_long_send(1, 1, MAV.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        if conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is not None:
            out.append((time.perf_counter() - start) * 1000)
    return out


def failsafe_delay_s(conn: mavutil.mavfile, vehicle: SimVehicle) -> float:
    conn.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.mav.command_long_send(1, 1, MAV.MAV_CMD_NAV_TAKEOFF, 0, *[float("nan")] * 7)
    while not (vehicle.state().in_air and vehicle.state().mode == "HOLD"):
        time.sleep(0.02)
    for _attempt in range(3):  # a request can be lost on a busy machine: ask again, judge by the vehicle
        for _ in range(10):
            conn.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0x5C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        conn.mav.command_long_send(1, 1, MAV.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 1.0
        while vehicle.state().mode != "OFFBOARD" and time.monotonic() < deadline:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0x5C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        if vehicle.state().mode == "OFFBOARD":
            break
    else:
        raise SystemExit(f"offboard not engaged (mode {vehicle.state().mode}); events: {vehicle.events[-5:]}")
    conn.mav.set_position_target_local_ned_send(0, 1, 1, 8, 0x5C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    last = time.monotonic()
    while vehicle.state().mode == "OFFBOARD":
        time.sleep(0.002)
    return time.monotonic() - last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="telemetry sampling time")
    args = parser.parse_args()
    port = free_udp_port()
    params = {"MPC_TKO_SPEED": 3.0, "MIS_TAKEOFF_ALT": 2.0}
    rows = [("dynamics.step cost", f"{step_cost_us():.1f} us")]
    with SimVehicle(f"udpout:127.0.0.1:{port}", params=params) as vehicle:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        counts = telemetry_rates(conn, args.seconds)
        rows.append(
            ("physics lag behind wall clock", f"{(vehicle.now() - vehicle.state().t_s) * 1000:.1f} ms")
        )
        rows += [(f"{name} rate", f"{counts[name] / args.seconds:.1f} Hz") for name in RATE_MESSAGES]
        lat = ack_latencies_ms(conn)
        rows.append(
            ("COMMAND_ACK round trip (median / max)", f"{statistics.median(lat):.2f} / {max(lat):.2f} ms")
        )
        rows.append(("offboard loss -> Hold (COM_OF_LOSS_T 1 s)", f"{failsafe_delay_s(conn, vehicle):.3f} s"))
        conn.close()
    print("| measure | value |\n|---|---|")
    for name, value in rows:
        print(f"| {name} | {value} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
