"""The fast path above other work in the OS scheduler: per-thread niceness (Linux).

The fast path (frame reading, the tracker, the setpoint stream) and the models (SAM, DINO, searches) share
the CPU with each other and with whatever else the machine runs (the operator's browser raises its own GPU
and compositor threads to nice -8 where it may). A thread's nice value is its own on Linux and a new thread
inherits its creator's, so:
- the fast path's threads (the vision loop, which opens the frame reader, and the flight loop) raise
  themselves (`raise_this_thread`, `server.fast_path_priority`) where the OS allows it (root, CAP_SYS_NICE
  or an RLIMIT_NICE, e.g. `LimitNICE=` of a systemd unit), and run real-time (SCHED_RR,
  `make_this_thread_realtime`, `server.fast_path_realtime`) where it allows that, which also puts them
  before other sessions' programs; elsewhere they say once that they could not;
- the session's worker thread lowers itself (`lower_this_thread`) before it runs any job;
- onnxruntime creates an InferenceSession's intra-op threads when the session is created, so the session
  is created on a short-lived thread that lowered itself first (`call_lowered`): those threads inherit it.
With nice +5 against the fast path's 0 the kernel gives a busy model thread about a third of the weight
of a runnable fast-path thread (+10: a tenth): the models take what the fast path leaves, and all of it
when it idles.
Elsewhere (no per-thread niceness) these are no-ops that say so once at DEBUG.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Callable
from typing import TypeVar

log = logging.getLogger(__name__)
T = TypeVar("T")


def lower_this_thread(nice: int) -> int | None:
    """Raise the calling thread's nice value by `nice` (>= 0; capped at 19); a thread that inherited the
    real-time policy from its creator returns to the normal one first (nice means nothing to SCHED_RR).

    Returns:
        The thread's new nice value, None when this platform cannot set it per thread.
    """
    if not sys.platform.startswith("linux"):
        return None
    _normal_policy()  # a model thread never runs real-time, whatever its nice
    if nice <= 0:
        return None
    tid = threading.get_native_id()
    try:
        value = min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(nice))
        os.setpriority(os.PRIO_PROCESS, tid, value)
    except OSError as exc:
        log.debug("cannot lower thread %d's priority: %s", tid, exc)
        return None
    return value


_warned: set[str] = set()


def raise_this_thread(amount: int, what: str = "the fast path") -> int | None:
    """Lower the calling thread's nice value by `amount` (>= 0), as far as RLIMIT_NICE allows.

    Returns:
        The thread's new nice value, None when nothing changed (amount 0, not Linux, or not permitted: then
        a WARNING once per `what` says so and why).
    """
    if amount <= 0 or not sys.platform.startswith("linux"):
        return None
    import resource

    tid = threading.get_native_id()
    now = os.getpriority(os.PRIO_PROCESS, tid)
    want = max(-20, now - int(amount))
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)  # without CAP_SYS_NICE the lowest nice is 20 - soft
    allowed = -20 if soft == resource.RLIM_INFINITY else 20 - int(soft)
    why = f"RLIMIT_NICE {soft} allows nice {allowed} at the lowest"
    for value in dict.fromkeys((want, max(want, allowed))):  # CAP_SYS_NICE first, else what the limit allows
        if value >= now:
            continue
        try:
            os.setpriority(os.PRIO_PROCESS, tid, value)
            return value
        except OSError as exc:
            why = str(exc)
    if what not in _warned:
        _warned.add(what)
        log.warning(
            "%s runs at nice %d, not %d (%s): it shares the CPU equally with other programs; grant "
            "CAP_SYS_NICE or an RLIMIT_NICE (docs/tracking.md, Priorities) to keep it ahead of them",
            what, now, want, why,
        )  # fmt: skip
    return None


def make_this_thread_realtime(priority: int, what: str = "the fast path") -> bool:
    """Put the calling thread (and the threads it creates later) under SCHED_RR at `priority` (1..99).

    Per-thread nice only ranks threads inside one autogroup (one login session): a browser in its own
    session still takes its half of the CPU whatever our nice. A real-time thread runs before every normal
    one, of any session, as a control loop needs; it stays cheap because the fast path sleeps between
    frames (the kernel also keeps 5 % of each period for normal threads). Permitted to root, CAP_SYS_NICE
    or an RLIMIT_RTPRIO >= priority (e.g. `LimitRTPRIO=` of a systemd unit); elsewhere a WARNING once per
    `what` says so, and the caller's nice value is what it has.

    Returns:
        True when the thread now runs SCHED_RR.
    """
    if priority <= 0 or not sys.platform.startswith("linux") or not hasattr(os, "SCHED_RR"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(int(priority)))
        return True
    except OSError as exc:
        if what not in _warned_rt:
            _warned_rt.add(what)
            log.warning(
                "%s cannot run real-time (SCHED_RR %d: %s): a busy browser or program in another session "
                "can delay it; grant CAP_SYS_NICE or an RLIMIT_RTPRIO (docs/tracking.md, Priorities)",
                what, priority, exc,
            )  # fmt: skip
        return False


_warned_rt: set[str] = set()


def raise_fast_path(nice_amount: int, realtime: int, what: str) -> bool:
    """The calling fast-path thread: nice lowered by `nice_amount` (raise_this_thread), then SCHED_RR at
    `realtime` (make_this_thread_realtime; 0: not). True when either took effect."""
    niced = raise_this_thread(nice_amount, what) is not None
    return make_this_thread_realtime(realtime, what) or niced


def _normal_policy() -> None:
    """Back to SCHED_OTHER (always permitted) where the thread inherited SCHED_RR."""
    if hasattr(os, "SCHED_OTHER") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            log.debug("cannot return thread to SCHED_OTHER: %s", exc)


def set_this_thread_nice(value: int) -> None:
    """Set the calling thread's nice value, under the normal policy (Linux; raising it always works,
    lowering may not)."""
    if sys.platform.startswith("linux"):
        _normal_policy()
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), int(value))
        except OSError as exc:
            log.debug("cannot set thread nice %d: %s", value, exc)


def name_this_thread(name: str | None = None) -> None:
    """Give the calling thread's OS thread this name (default its Python name; Linux keeps 15 bytes), so
    `top -H`, `ps -L`, py-spy and /proc/PID/task/TID/comm tell the GCS's threads apart (else all "python")."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    raw = (name or threading.current_thread().name).encode(errors="replace")[:15]
    try:
        ctypes.CDLL(None, use_errno=True).prctl(15, ctypes.c_char_p(raw), 0, 0, 0)  # 15: PR_SET_NAME
    except (OSError, AttributeError) as exc:
        log.debug("cannot name thread %r: %s", raw, exc)


def thread_nice() -> int | None:
    """The calling thread's nice value (Linux), else None."""
    if not sys.platform.startswith("linux"):
        return None
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def call_lowered(fn: Callable[[], T], nice: int) -> T:
    """`fn()` run on a new thread whose nice value was raised by `nice` first (threads it creates inherit
    it); its result returned, its exception raised here."""
    if nice <= 0:
        return fn()
    box: dict[str, object] = {}

    def run() -> None:
        lower_this_thread(nice)
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    t = threading.Thread(target=run, name="lowered-init", daemon=True)
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]  # type: ignore[misc]
    return box["value"]  # type: ignore[return-value]
