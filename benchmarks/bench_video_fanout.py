"""/ws/video fan-out: the cost of N video clients to the server and /api/status, deflate on and off.

    python benchmarks/bench_video_fanout.py [--clients 0 8 50] [--seconds 12]

The server is the real app (create_app) on uvicorn in a child process, with the web tests' scripted
mission (30 fps of 640x480 JPEGs, no models), so only the fan-out is measured. For each deflate setting
and each client count (run twice, interleaved), the clients read /ws/video from threads of this process
while one more thread times GET /api/status every 50 ms; the row has its median and p95 and the server's
CPU over the phase. `tar-gcs serve` runs with deflate off (server/commands/serve.py).
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil
from websockets.sync.client import connect

REPO = Path(__file__).resolve().parents[1]
TOKEN = "fanout-token"
PROTOCOLS = ["tar-gcs", "tar-token." + TOKEN.encode().hex()]


def serve(deflate: bool) -> None:
    """The child: the app with a ScriptedMission on a free port; prints its URL."""
    import uvicorn

    sys.path.insert(0, str(REPO))
    from server.app import create_app
    from server.settings import Settings
    from tests.web.scripted_mission import ScriptedMission

    app = create_app(
        Settings(server={"max_video_clients": 100}), mission_factory=ScriptedMission, token=TOKEN
    )
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    print(f"http://127.0.0.1:{sock.getsockname()[1]}", flush=True)
    uvicorn.Server(uvicorn.Config(app, log_level="warning", ws_per_message_deflate=deflate)).run(
        sockets=[sock]
    )


def phase(url: str, proc: psutil.Process, clients: int, seconds: float) -> tuple[float, float, float]:
    """(/api/status median ms, p95 ms, server CPU %) with `clients` video readers."""
    stop = threading.Event()

    def reader() -> None:
        try:
            with connect(
                url.replace("http", "ws") + "/ws/video", subprotocols=PROTOCOLS, max_size=2**24
            ) as c:
                while not stop.is_set():
                    c.recv(timeout=5)
        except Exception:  # the phase ended or the server closed: either way this reader is done
            pass

    threads = [threading.Thread(target=reader, daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    time.sleep(1.0)
    proc.cpu_percent()
    lat = []
    with httpx.Client(base_url=url, timeout=30.0) as c:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.perf_counter()
            c.get("/api/status")
            lat.append((time.perf_counter() - t0) * 1e3)
            time.sleep(0.05)
    cpu = proc.cpu_percent()
    stop.set()
    for t in threads:
        t.join(6.0)
    return float(np.median(lat)), float(np.percentile(lat, 95)), cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, nargs="+", default=[0, 8, 50])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--serve", choices=["deflate", "plain"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.serve == "deflate")
        return 0
    print("| permessage-deflate | video clients | /api/status median ms | p95 ms | server CPU % |")
    print("|---|---|---|---|---|")
    for mode in ("deflate", "plain"):
        cmd = [sys.executable, __file__, "--serve", mode]
        child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)
        try:
            url = (child.stdout.readline() if child.stdout else "").strip()
            proc = psutil.Process(child.pid)
            for clients in args.clients * 2:
                med, p95, cpu = phase(url, proc, clients, args.seconds)
                on = "on" if mode == "deflate" else "off"
                print(f"| {on} | {clients} | {med:.0f} | {p95:.0f} | {cpu:.0f} |")
        finally:
            child.kill()
            child.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
