"""`tar-sim` as a child process: the one starter that `tar-gcs fly` / `eval`, the tests and the benchmarks
share.

The ports are chosen once, when the object is made: RTSP (TCP), MAVLink and truth (UDP), all on 127.0.0.1.
So `start()` after `stop()` or `kill()` brings the simulator back on the same endpoints, like a link or
stream that drops and returns. `start()` waits for tar-sim's `truth:` line, which it prints once every
part is up. The child runs in its own session, so a Ctrl-C reaches only the GCS, which lands first and
then stops the simulator. On Linux tar-sim also asks for SIGTERM when its parent dies (PR_SET_PDEATHSIG,
sim.cli), so none is left behind.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mavudp.link import free_udp_port
from server.experiments.errors import EvalError

REPO = Path(__file__).resolve().parents[2]  # holds the `sim` package the child runs


class SimStartError(EvalError):
    """tar-sim exited or hung while starting (the message ends with its last words)."""


@dataclass(frozen=True)
class SimEndpoints:
    """How the GCS reaches a running simulator: RTSP URL, MAVSDK URL, truth URL (udp://HOST:PORT), and
    its camera's lens as tar-sim announced it (`lens:`): the horizontal field of view and the optical axis'
    pitch from the body's forward axis (-90 = straight down), degrees; None before it started."""

    video_url: str
    mavlink_url: str
    truth_url: str
    hfov_deg: float | None = None
    camera_pitch_deg: float | None = None


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (bind port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def end_process(proc: subprocess.Popen, sig: int, timeout_s: float) -> int | None:
    """Send `sig` to a running child, wait up to timeout_s, then SIGKILL; returns its exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


class SimProcess:
    """One `tar-sim --scenario NAME` child.

    Args:
        scenario: scenario name (configs/scenarios) or YAML path.
        log_path: file that gets the simulator's stdout and stderr (default: neither is kept on disk).
        fps: render and truth rate, Hz.
        camera: tar-sim's camera: "sensor" (a real camera's effects, its default) or "clean".
        truth_path: tar-sim also writes every frame's truth record here (JSONL, from its first frame: the
            query phase too, which the run record, started at engage, does not hold).
        template_path: tar-sim writes a picture of its target here before it starts (`--template`: the
            texture rotated and rescaled, not a frame crop), for a template query.
        frames_log: tar-sim writes when each frame left its encoder here (`--frames-log`: JSONL).
    """

    def __init__(
        self, scenario: str, *, log_path: Path | None = None, fps: float = 30.0, camera: str = "sensor",
        truth_path: Path | None = None, template_path: Path | None = None, frames_log: Path | None = None,
    ) -> None:  # fmt: skip
        self.scenario, self.log_path, self.fps, self.camera = scenario, log_path, fps, camera
        self.truth_path, self.template_path, self.frames_log = truth_path, template_path, frames_log
        self.rtsp_port, self.mavlink_port, self.truth_port = free_tcp_port(), free_udp_port(), free_udp_port()
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []  # its stdout, this start's
        self._stderr: deque[str] = deque(maxlen=200)
        self._log: IO[str] | None = None
        self._log_lock = threading.Lock()
        self._readers: list[threading.Thread] = []

    @property
    def endpoints(self) -> SimEndpoints:
        """The GCS's side: RTSP URL, MAVSDK URL (the GCS listens, the simulator sends), truth URL, lens."""
        lens = dict(
            kv.split("=", 1)
            for ln in self.lines
            if ln.startswith("lens: ")
            for kv in ln[6:].split()
            if "=" in kv
        )
        num = {k: float(lens[k]) for k in ("hfov_deg", "tilt_deg") if k in lens}
        return SimEndpoints(
            f"rtsp://127.0.0.1:{self.rtsp_port}/live",
            f"udpin://127.0.0.1:{self.mavlink_port}",
            f"udp://127.0.0.1:{self.truth_port}",
            num.get("hfov_deg"),
            num.get("tilt_deg"),  # tar-sim's camera tilt is this pitch
        )

    def command(self) -> list[str]:
        """The child's command line."""
        cmd = [sys.executable, "-m", "sim.cli", "--scenario", self.scenario, "--fps", f"{self.fps:g}",
               "--mavlink", f"udpout:127.0.0.1:{self.mavlink_port}", "--rtsp-port", str(self.rtsp_port),
               "--truth-udp", f"127.0.0.1:{self.truth_port}", "--camera", self.camera]  # fmt: skip
        for flag, path in (("--truth", self.truth_path), ("--template", self.template_path),
                           ("--frames-log", self.frames_log)):  # fmt: skip
            if path is not None:
                cmd += [flag, str(path)]
        return cmd

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, timeout_s: float = 40.0) -> SimEndpoints:
        """Start the simulator (nothing when it runs) and wait until it is up. Raises SimStartError."""
        if self.running:
            return self.endpoints
        self.lines, self._stderr = [], deque(maxlen=200)
        if self.log_path is not None and self._log is None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        # tar-sim asks the kernel for SIGTERM when this process dies (sim.cli); a preexec_fn doing it
        # between fork and exec can deadlock the fork of a process with threads (a running Mission)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "TAR_SIM_DIE_WITH_PARENT": str(os.getpid())}
        self.proc = subprocess.Popen(
            self.command(), cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True,
        )  # fmt: skip
        self._readers = [
            threading.Thread(target=self._pump, args=(stream, into), name=f"tar-sim-{n}", daemon=True)
            for n, stream, into in (
                ("out", self.proc.stdout, self.lines),
                ("err", self.proc.stderr, self._stderr),
            )
        ]
        for t in self._readers:
            t.start()
        deadline = time.monotonic() + timeout_s
        while not any(line.startswith("truth:") for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                why = f"exited with {self.proc.returncode}" if self.proc.poll() is not None else "hung"
                self.stop()
                raise SimStartError(
                    f"tar-sim {why} while starting scenario {self.scenario!r}: {self.last_words()}"
                )
            time.sleep(0.05)
        return self.endpoints

    def _pump(self, stream: IO[str], into: list[str] | deque[str]) -> None:
        for line in stream:
            into.append(line.rstrip("\n"))
            with self._log_lock:
                if self._log is not None and not self._log.closed:
                    self._log.write(line)
                    self._log.flush()

    def last_words(self, lines: int = 8) -> str:
        """Its last stderr lines (else its last stdout line), joined by " | "."""
        tail = list(self._stderr)[-lines:] or [ln for ln in self.lines[-1:] if ln.strip()]
        return " | ".join(tail) or "(no output)"

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait, SIGKILL if needed. Idempotent. Returns the exit code (None if not running)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        code = end_process(proc, signal.SIGTERM, timeout_s)
        for t in self._readers:
            t.join(2.0)
        return code

    def kill(self) -> None:
        """SIGKILL: the abrupt loss of video, link and truth at once (start() brings them back)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
        self.proc = None

    def close(self) -> None:
        """Stop it and close its log."""
        self.stop()
        with self._log_lock:
            if self._log is not None:
                self._log.close()

    def __enter__(self) -> SimProcess:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
