"""Telling that the vehicle rebooted (or was restarted) under a live link.

A reboot faster than the link timeout never shows as a lost link: heartbeats keep coming, now from a fresh
autopilot that is disarmed on the ground, not in offboard, and knows nothing of the GCS's follow. Two
signs are visible through MAVSDK's telemetry:

- the autopilot's boot time (the `time_boot_ms` of its ATTITUDE messages, MAVSDK's
  `EulerAngle.timestamp_us`) goes back by more than BOOT_BACK_S;
- the vehicle goes from armed to disarmed while it was in the air a moment before, the GCS did not ask
  for a disarm and it was not landing (PX4 refuses a disarm in the air; only a reboot, a kill switch or
  flight termination do it; a landing passes through LANDING, and COM_DISARM_LAND may disarm at once).

(The heartbeat's packet sequence restarting at 0 would be a third sign, but MAVSDK does not hand out the
sequence numbers.) One reboot raises one alarm: a new one needs the boot time to have advanced again.
"""

from __future__ import annotations

import math

BOOT_BACK_S = 1.0  # UDP may reorder messages by milliseconds; a boot clock going back 1 s is a new boot
IN_AIR_MEMORY_S = 1.0  # "in the air a moment before": the armed and in_air streams update separately
DISARM_GRACE_S = 5.0  # a disarm the GCS asked for within this long is not a surprise


class RebootDetector:
    """Feed it the vehicle's telemetry as it comes; each method returns a one-line alarm or None.

    Times are the caller's monotonic clock, s; boot timestamps the autopilot's, microseconds.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._boot_us: int | None = None
        self._armed: bool | None = None
        self._in_air_at = -math.inf
        self._disarm_asked_at = -math.inf
        self._landing_at = -math.inf

    def boot_time(self, timestamp_us: int) -> str | None:
        """One boot timestamp (0 means "not sent" and is ignored)."""
        if timestamp_us <= 0:
            return None
        prev, self._boot_us = self._boot_us, int(timestamp_us)
        if prev is not None and prev - timestamp_us > BOOT_BACK_S * 1e6:
            back = f"from {prev / 1e6:.1f} s to {timestamp_us / 1e6:.1f} s"
            return f"vehicle rebooted: its boot time went back {back}"
        return None

    def in_air(self, value: bool, now: float) -> None:
        if value:
            self._in_air_at = now

    def landed_state(self, name: str, now: float) -> None:
        """MAVSDK's LandedState name ("IN_AIR", "LANDING", "ON_GROUND", ...)."""
        if name == "LANDING":
            self._landing_at = now

    def disarm_asked(self, now: float) -> None:
        """The GCS commanded a disarm (or a kill): the disarm that follows is expected."""
        self._disarm_asked_at = now

    def armed(self, value: bool, now: float) -> str | None:
        prev, self._armed = self._armed, bool(value)
        if prev and not value:
            flying = now - self._in_air_at <= IN_AIR_MEMORY_S
            asked = now - self._disarm_asked_at <= DISARM_GRACE_S
            landed = now - self._landing_at <= DISARM_GRACE_S
            if flying and not asked and not landed:
                return "vehicle disarmed in the air without a command (reboot, kill or flight termination)"
        return None
