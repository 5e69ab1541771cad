"""Hostile template uploads against a running `tar-gcs serve`: answer time, /api/status latency, RSS.

    python benchmarks/bench_uploads.py [--url http://127.0.0.1:8000] [--pid PID] [--token T]

Without --url it starts `tar-gcs serve` itself (no simulator: the uploads need no vehicle or video) on a
free port and stops it after. Each case uploads one picture while a second thread polls /api/status every
50 ms; the table has the upload's status code and time, the worst and 95th-percentile /api/status time
during it, and the server's RSS before, at peak (sampled every 20 ms) and 2 s after.
"""

from __future__ import annotations

import argparse
import os
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import cv2
import httpx
import numpy as np
import psutil

REPO = Path(__file__).resolve().parent.parent


def png_bomb(w: int, h: int) -> bytes:
    """A valid one-colour w x h RGB PNG (20000x20000: 1.2 MB on disk, 1.2 GB decoded)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    co = zlib.compressobj(9)
    row = b"\x00" * (1 + 3 * w)
    idat = b"".join(co.compress(row) for _ in range(h)) + co.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def blocks(h: int, w: int) -> np.ndarray:
    """HxWx3 uint8 of flat blocks (compresses well: a large picture under the 10 MB upload cap)."""
    y, x = np.indices((h, w))
    return np.stack([(x // 24) % 256, (y // 16) % 256, np.full_like(x, 128)], axis=2).astype(np.uint8)


def cases() -> list[tuple[str, bytes]]:
    return [
        ("PNG bomb 20000x20000 (400 MP)", png_bomb(20_000, 20_000)),
        ("PNG 6000x4000 (24 MP, allowed)", cv2.imencode(".png", blocks(4000, 6000))[1].tobytes()),
        ("JPEG 4000x3000 (12 MP, allowed)", cv2.imencode(".jpg", blocks(3000, 4000))[1].tobytes()),
    ]


def measure(url: str, token: str, pid: int, data: bytes) -> dict[str, float]:
    proc = psutil.Process(pid)
    rss0 = proc.memory_info().rss
    peak = [rss0]
    lat: list[float] = []
    done = threading.Event()

    def poll_status() -> None:
        with httpx.Client(timeout=10.0) as c:
            while not done.is_set():
                t0 = time.perf_counter()
                c.get(url + "/api/status")
                lat.append(time.perf_counter() - t0)
                time.sleep(0.05)

    def poll_rss() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.02)

    threads = [threading.Thread(target=f) for f in (poll_status, poll_rss)]
    for th in threads:
        th.start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    r = httpx.post(
        url + "/api/target/template",
        files={"image": ("t.png", data, "application/octet-stream")},
        headers={"Authorization": f"Bearer {token}"},
        timeout=120.0,
    )
    upload_s = time.perf_counter() - t0
    time.sleep(0.5)
    done.set()
    for th in threads:
        th.join()
    time.sleep(2.0)
    rss_after = proc.memory_info().rss
    lat_ms = np.array(lat) * 1e3
    return {
        "code": r.status_code,
        "upload_s": upload_s,
        "status_max_ms": float(lat_ms.max()),
        "status_p95_ms": float(np.percentile(lat_ms, 95)),
        "rss0_mb": rss0 / 2**20,
        "peak_mb": (peak[0] - rss0) / 2**20,
        "after_mb": (rss_after - rss0) / 2**20,
    }


def start_server(token: str) -> tuple[subprocess.Popen[bytes], str]:
    sys.path.insert(0, str(REPO))
    from mavudp.link import free_udp_port
    from server.experiments.sim_process import free_tcp_port

    port = free_tcp_port()
    env = {
        **os.environ,
        "TAR_GCS_TOKEN": token,
        "TAR_GCS_CONNECTION__MAVLINK_URL": f"udpin://127.0.0.1:{free_udp_port()}",
        "TAR_GCS_SERVER__RUNS_DIR": "/tmp/bench-uploads-runs",
    }
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        str(port),
        "--viser-port",
        str(free_tcp_port()),
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(url + "/api/status", timeout=1.0).status_code == 200:
                return proc, url
        except httpx.TransportError:
            time.sleep(0.2)
    proc.kill()
    raise SystemExit("tar-gcs serve did not answer")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url")
    ap.add_argument("--pid", type=int)
    ap.add_argument("--token", default="bench-token")
    args = ap.parse_args()
    proc = None
    if args.url is None:
        proc, url = start_server(args.token)
        pid = proc.pid
        time.sleep(5.0)  # let the models load: their RSS is not the upload's
    else:
        url, pid = args.url, args.pid
    try:
        print(
            "| upload | answer | time s | /api/status max ms | p95 ms | RSS MB | peak +MB | +MB 2 s after |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for name, data in cases():
            m = measure(url, args.token, pid, data)
            print(
                f"| {name}, {len(data) / 1e6:.1f} MB | {m['code']} | {m['upload_s']:.2f} | "
                f"{m['status_max_ms']:.0f} | {m['status_p95_ms']:.0f} | {m['rss0_mb']:.0f} | "
                f"{m['peak_mb']:.0f} | {m['after_mb']:.0f} |"
            )
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
