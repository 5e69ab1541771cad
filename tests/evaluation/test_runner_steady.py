"""The eval runner engages only after tracking has held steady (as an operator would)."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import pytest

from server.experiments.runner import EvalError, wait_steady_tracking
from server.pipeline.types import TrackState, TrackStatus


class Flicker:
    """A mission double whose track state follows a schedule of (seconds, state)."""

    def __init__(self, schedule: list[tuple[float, TrackStatus]]) -> None:
        self.t0 = time.monotonic()
        self.schedule = schedule

    @property
    def latest(self) -> SimpleNamespace:
        elapsed = time.monotonic() - self.t0
        state = TrackStatus.ACQUIRING
        for start, st in self.schedule:
            if elapsed >= start:
                state = st
        return SimpleNamespace(track=TrackState(frame=0, t=0.0, state=state))


def test_waits_through_a_flicker_until_tracking_holds():
    m = Flicker([(0.0, TrackStatus.TRACKING), (0.2, TrackStatus.LOST), (0.3, TrackStatus.TRACKING)])
    t0 = time.monotonic()
    asyncio.run(wait_steady_tracking(m, hold_s=0.4, timeout_s=3.0))
    assert time.monotonic() - t0 >= 0.3 + 0.4 - 0.05  # the flicker restarted the hold


def test_times_out_when_tracking_never_holds():
    m = Flicker([(0.0, TrackStatus.TRACKING), (0.1, TrackStatus.LOST)])
    with pytest.raises(EvalError, match="did not hold"):
        asyncio.run(wait_steady_tracking(m, hold_s=0.5, timeout_s=0.6))
