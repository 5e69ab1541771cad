"""Real-time scheduling for the simulated drone's own-hardware parts (Linux SCHED_RR, where permitted).

A drone's autopilot, camera encoder and radio run on their own hardware; tar-sim runs them on the machine
it shares with the GCS under test and a browser. Its vehicle threads and its GStreamer threads therefore
run SCHED_RR (root, CAP_SYS_NICE or an RLIMIT_RTPRIO permits it), below the GCS fast path's priority, so
that a load on the machine measures the GCS, not a starved simulator. The renderer (the camera's
picture) keeps normal priority: it is the heavy part, and a stall there is reported as the camera's.
"""

from __future__ import annotations

import os


def realtime(priority: int, tid: int = 0) -> bool:
    """Thread `tid` (0: the calling one) under SCHED_RR at `priority`; False where not (or priority 0)."""
    if priority <= 0 or not hasattr(os, "SCHED_RR"):
        return False
    try:
        os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(priority))
    except OSError:
        return False
    return True
