"""The models in a process of their own: the session's jobs (server.pipeline.jobs) run there.

Why: the fast path (frame reader, tracker, setpoint stream) shares one interpreter lock with whatever Python
runs beside it in its process. A model job holds that lock between model calls (mask post-processing,
candidate tests, calibration); when the OS puts the job's thread aside while it holds the lock (the
machine also runs the operator's browser and the simulator), the fast path waits, however high its own
priority. In a process of its own, the models share no lock with the fast path, and the scheduler can put
the whole process behind it (`models.nice`).

The child is a fresh interpreter (`python -m server.pipeline.model_process FD`, not multiprocessing's
spawn, which would import the caller's main script again) joined to this one by a socket pair.
What crosses the boundary, one job at a time (the session's single worker thread is the only caller):
- parent -> child: ("job", seq, the job without its frame's pixels, the frame's place in the shared slot,
  the policy, the detector's live settings), or ("stop",);
- parent -> child, first: (settings, log level, the cancel flag's shared-memory name, the nice value to
  run at: the creating thread's plus `models.nice`, so a restart from a lowered thread lowers no further);
- child -> parent: ("ready", the detector's settings) or ("load_error", line) once at start; then per job
  any number of ("log", logger name, level, message, time) and one ("result", seq, Result) or
  ("failed", seq, line).
The frame's pixels go through one shared-memory slot that the parent writes before it sends a job and does
not touch again until that job's answer (or the child's end) arrives; the child copies them out first.
A cancel writes the job's seq into a shared 8-byte flag that the child's checkpoints read (Job.cancelled).
Trackers never cross: a found box comes back with Result.follow and the session catches a tracker up on
its own frames (worker.caught_up).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from server.pipeline.errors import ModelError, PipelineError, one_line
from server.pipeline.policy import TrackPolicy
from server.pipeline.priority import thread_nice
from server.pipeline.types import Frame
from server.pipeline.worker import Job, Result

log = logging.getLogger(__name__)

LIVE_ATTRS = ("proposals", "threshold", "margin")
"""Detector attributes a running session may change (server.pipeline.session_settings.DETECTOR_FIELDS)."""

_POLL_S = 0.05  # how often a waiting run_job looks at its job's cancel event
_ALL = np.iinfo(np.int64).max  # the cancel flag's value that cancels every job, sent or not
_ROOT = Path(__file__).resolve().parents[2]  # the directory that holds the `server` package


class ModelProcess:
    """The real models (server.pipeline.detect.load_detector) in a child process, run job by job.

    Args:
        settings: the app's server.settings.Settings (models and vision sections are used).
        start_timeout_s: the longest wait for the child to load the models.

    Raises:
        ModelError: the models could not be loaded (the child's own message), or the child did not start.
    """

    def __init__(self, settings: Any, *, start_timeout_s: float = 180.0) -> None:
        self._settings = settings
        self._timeout_s = float(start_timeout_s)
        self._nice = min(19, (thread_nice() or 0) + int(settings.models.nice))
        self._flag = SharedMemory(create=True, size=8)
        self._cancel = np.ndarray((1,), np.int64, buffer=self._flag.buf)  # seq of the newest cancelled job
        self._cancel[0] = -1
        self._seq = 0
        self._shm: SharedMemory | None = None
        self._lock = threading.Lock()
        self.proposals: str = settings.vision.proposals
        self.threshold: float = float(settings.vision.similarity_threshold)
        self.margin: float = float(settings.vision.margin)
        self._proc: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._closed = False
        try:
            ready = self._start()
        except BaseException:
            self._free()
            raise
        for a, v in ready.items():  # the detector's own values; a restart keeps the live ones
            setattr(self, a, v)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def run_job(self, job: Job, policy: TrackPolicy) -> Result:
        """Run `job` in the child and wait for its result (the caller's thread waits without the GIL).

        A job whose `cancelled` event is set while it runs is told to stop at its next stage. When the
        child died, a new one is started first.

        Raises:
            ModelError: the job raised in the child (its line), the child died before or during it (it is
                started again for the next job), a restart failed, or the process was closed.
        """
        with self._lock:
            if self._closed:
                raise ModelError("the model process was closed")
            if self._proc is None or self._proc.poll() is not None:
                log.warning("the model process is not running: starting it again")
                self._start()
            assert self._conn is not None
            self._seq += 1
            seq = self._seq
            where = self._put_frame(job.frame)
            # The wire copy leaves out the frame (it goes through shared memory) and the event; the child
            # puts both back before the job runs.
            geometry = True if job.geometry is not None else None
            wire = dataclasses.replace(job, frame=None, cancelled=None, geometry=geometry)  # type: ignore[arg-type]
            live = {a: getattr(self, a) for a in LIVE_ATTRS}
            try:
                self._conn.send(("job", seq, wire, where, policy, live))
            except OSError:
                self._ended(job)
            while True:
                if job.cancelled.is_set():
                    self._cancel[0] = seq
                if not self._conn.poll(_POLL_S):
                    continue
                try:
                    msg = self._conn.recv()
                except (EOFError, OSError):
                    self._ended(job)
                if msg[0] == "log":
                    _emit(*msg[1:])
                elif msg[0] == "result" and msg[1] == seq:
                    return msg[2]
                elif msg[0] == "failed" and msg[1] == seq:
                    raise ModelError(f"{job.kind} job failed in the model process: {msg[2]}")

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the child and free the shared memory (once; later calls do nothing). A running job is
        cancelled; when it has not stopped within `timeout_s` (one long model call), the child is
        terminated and that job fails in its caller."""
        if self._closed:
            return
        self._closed = True
        self._cancel[0] = _ALL  # also a job that takes its seq after this line
        if not self._lock.acquire(timeout=timeout_s):
            proc = self._proc
            if proc is not None:
                log.warning("the model process did not stop its job in %.0f s: terminating it", timeout_s)
                proc.terminate()
            self._lock.acquire()
        try:
            if self._conn is not None:
                with contextlib.suppress(OSError, ValueError):
                    self._conn.send(("stop",))
            self._reap(timeout_s)
            self._free()
        finally:
            self._lock.release()

    # ---- parent side --------------------------------------------------------------------------------

    def _ended(self, job: Job) -> NoReturn:
        """Raise the error of a child that ended before answering `job` (after reaping it)."""
        code = self._reap()
        raise ModelError(
            f"the model process ended during the {job.kind} job of frame {job.frame.index} "
            f"(exit code {code}); it starts again with the next job"
        ) from None

    def _start(self) -> dict[str, Any]:
        """Start a child and wait for its models; returns the detector's LIVE_ATTRS values."""
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "server.pipeline.model_process", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
                process_group=0,  # a Ctrl-C in the terminal is the parent's to handle, never the child's
            )  # fmt: skip
        except OSError as exc:
            ours.close()
            raise ModelError(f"cannot start the model process: {one_line(exc)}") from exc
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        level = logging.getLogger("server").getEffectiveLevel()
        self._conn.send((self._settings, level, self._flag.name, self._nice))
        deadline = time.monotonic() + self._timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self._reap(1.0)
                raise ModelError(f"the model process did not load the models in {self._timeout_s:.0f} s")
            if not self._conn.poll(min(left, 1.0)):
                continue
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                code = self._reap()
                why = f"the model process ended while loading the models (exit code {code})"
                raise ModelError(why) from None
            if msg[0] == "log":
                _emit(*msg[1:])
            elif msg[0] == "load_error":
                self._reap()
                raise ModelError(msg[1])
            elif msg[0] == "ready":
                log.info("models loaded in process %d", self._proc.pid)
                return dict(msg[1])

    def _put_frame(self, frame: Frame) -> tuple[str, tuple[int, ...], str, int, float, float]:
        """Copy the frame's pixels into the shared slot (grown when too small); where the child finds them."""
        image = np.ascontiguousarray(frame.image)
        if self._shm is None or self._shm.size < image.nbytes:
            if self._shm is not None:
                self._shm.close()
                self._shm.unlink()
            self._shm = SharedMemory(create=True, size=max(1, image.nbytes))
        np.ndarray(image.shape, image.dtype, buffer=self._shm.buf)[...] = image
        return (self._shm.name, image.shape, image.dtype.str, frame.index, frame.t, frame.received_monotonic)

    def _reap(self, timeout_s: float = 2.0) -> int | None:
        """Wait for the child to end (terminate, then kill, when it does not); its exit code."""
        proc, self._proc = self._proc, None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if proc is None:
            return None
        for stop in (None, proc.terminate, proc.kill):
            if stop is not None:
                stop()
            with contextlib.suppress(subprocess.TimeoutExpired):
                return proc.wait(timeout_s if stop is None else 2.0)
        return proc.poll()

    def _free(self) -> None:
        """Unlink the frame slot and the cancel flag (nothing may touch `_cancel` after this)."""
        for shm in (self._shm, self._flag):
            if shm is not None:
                with contextlib.suppress(FileNotFoundError):
                    shm.close()
                    shm.unlink()
        self._shm = None


def _emit(name: str, level: int, message: str, created: float, pid: int) -> None:
    """A log record of the child, handled by the parent's logger of the same name where that logger is
    enabled for its level (to its handlers)."""
    logger = logging.getLogger(name)
    if not logger.isEnabledFor(level):
        return
    record = logging.LogRecord(name, level, "model process", 0, message, None, None)
    record.created, record.processName, record.process = created, "tar-models", pid
    logger.handle(record)


# ---- child side ---------------------------------------------------------------------------------------


class _PipeLog(logging.Handler):
    """Sends the child's log records to the parent through the job connection."""

    def __init__(self, conn: Connection) -> None:
        super().__init__()
        self._conn = conn
        self.setFormatter(logging.Formatter("%(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(OSError, ValueError):  # the parent is gone: nobody to tell
            self._conn.send(
                ("log", record.name, record.levelno, self.format(record), record.created, record.process)
            )


class _Cancelled:
    """Job.cancelled in the child: set once the parent cancelled this job's seq or a later one."""

    def __init__(self, newest: np.ndarray, seq: int) -> None:
        self._newest, self._seq = newest, seq

    def is_set(self) -> bool:
        return bool(self._newest[0] >= self._seq)


def _attach(name: str) -> SharedMemory:
    """The parent's shared memory `name`; the parent alone unlinks it (this process's resource tracker
    would otherwise unlink it when this process ends)."""
    shm = SharedMemory(name=name)
    resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    return shm


def _serve(conn: Connection) -> None:
    """The child's body: load the models, then run jobs until "stop" or the parent's end."""
    from server.pipeline.detect import load_detector
    from server.pipeline.geometry import GeometryMatcher
    from server.pipeline.jobs import run_job
    from server.pipeline.priority import name_this_thread, set_this_thread_nice

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when this process ends
    settings, level, flag_name, nice = conn.recv()
    root = logging.getLogger()
    root.handlers = [_PipeLog(conn)]
    root.setLevel(level)
    name_this_thread("tar-models")
    set_this_thread_nice(nice)  # this thread, and the model threads it creates after this
    models = settings.models.model_copy(update={"nice": 0})  # lowered once, here
    flag = _attach(flag_name)
    cancel = np.ndarray((1,), np.int64, buffer=flag.buf)
    try:
        v = settings.vision
        detector = load_detector(
            models, proposals=v.proposals, threshold=v.similarity_threshold, margin=v.margin
        )
    except PipelineError as exc:
        conn.send(("load_error", str(exc)))
        return
    except Exception as exc:
        conn.send(("load_error", f"cannot load the models: {one_line(exc)}"))
        return
    geometry = GeometryMatcher()
    conn.send(("ready", {a: getattr(detector, a) for a in LIVE_ATTRS}))
    shm: SharedMemory | None = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] != "job":
            return
        _, seq, job, (name, shape, dtype, index, t, received), policy, live = msg
        try:
            if shm is None or shm.name != name:
                if shm is not None:
                    shm.close()
                shm = _attach(name)
            image = np.ndarray(shape, np.dtype(dtype), buffer=shm.buf).copy()
            job.frame = Frame(image, index, t, received)
            job.cancelled = _Cancelled(cancel, seq)
            job.geometry = geometry if job.geometry else None
            for a, v in live.items():
                setattr(detector, a, v)
            answer: tuple[Any, ...] = ("result", seq, run_job(job, detector, policy))
        except Exception as exc:  # one job's failure must not end the process
            logging.getLogger(__name__).exception("a %s job failed in the model process", job.kind)
            answer = ("failed", seq, one_line(exc, typed=True))
        try:
            conn.send(answer)
        except (OSError, ValueError):
            return  # the parent is gone


if __name__ == "__main__":
    _serve(Connection(int(sys.argv[1])))
