"""An oracle camera for follow tests: the truth box of a ground target seen by a down-looking pinhole camera.

The camera sits at the vehicle's position, looking straight down, image up = body forward, image right =
body right (the servo's convention). Units: NED metres, degrees, pixels.
"""

from __future__ import annotations

import asyncio
import math
import random
import time
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class DownCamera:
    """A down-looking pinhole camera, width x height pixels, horizontal field of view hfov_deg."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 70.0

    @property
    def focal_px(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    def box(
        self,
        drone_ned: tuple[float, float, float],
        yaw_deg: float,
        target_ned: tuple[float, float, float],
        target_size_m: float = 0.6,
    ) -> tuple[float, float, float, float] | None:
        """The target's box [x0, y0, x1, y1] in pixels, or None when its centre is out of view / behind."""
        dn, de = target_ned[0] - drone_ned[0], target_ned[1] - drone_ned[1]
        depth = target_ned[2] - drone_ned[2]
        if depth <= 0.1:
            return None
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        forward, right = dn * c + de * s, -dn * s + de * c
        f = self.focal_px
        x, y = self.width / 2.0 + f * right / depth, self.height / 2.0 - f * forward / depth
        if not (0.0 <= x <= self.width and 0.0 <= y <= self.height):
            return None
        half = 0.5 * f * target_size_m / depth
        return (x - half, y - half, x + half, y + half)


def circle_target(
    t: float, start: tuple[float, float], radius_m: float, speed_m_s: float
) -> tuple[float, float, float]:
    """A ground target (down = 0) on a circle through `start` (NE, m) at t = 0, centred radius_m north."""
    w = speed_m_s / radius_m
    return (start[0] + radius_m * (1.0 - math.cos(w * t)), start[1] + radius_m * math.sin(w * t), 0.0)


async def oracle_follow(
    sim: Any,
    session: Any,
    servo: Any,
    duration_s: float,
    radius_m: float = 3.0,
    speed_m_s: float = 0.6,
    box_noise_px: float = 0.0,
) -> list[tuple[float, float, bool, float]]:
    """Feed the servo the truth box of a circling target at 30 Hz, submit its commands to the session.

    Args:
        sim: a running SimVehicle (truth: its state()).
        session: an engaged OffboardSession.
        servo: a Servo.
        duration_s: how long to follow.
        box_noise_px: std of Gaussian jitter added to the box (a tracker's noise), pixels.

    Returns:
        (t_s, horizontal distance drone-target m, target in view, change of the servo's command since the
        previous frame m/s) per frame.
    """
    cam = DownCamera()
    s0 = sim.state()
    start = (s0.position_ned_m[0], s0.position_ned_m[1])
    t0 = time.monotonic()
    out: list[tuple[float, float, bool, float]] = []
    rng = random.Random(0)
    prev = (0.0, 0.0)
    while (t := time.monotonic() - t0) < duration_s:
        st = sim.state()
        target = circle_target(t, start, radius_m, speed_m_s)
        box = cam.box(st.position_ned_m, st.yaw_deg, target)
        if box is not None and box_noise_px > 0.0:
            dx, dy = rng.gauss(0.0, box_noise_px), rng.gauss(0.0, box_noise_px)
            box = (box[0] + dx, box[1] + dy, box[2] + dx, box[3] + dy)
        now = time.monotonic()
        cmd = servo.update(box, (cam.width, cam.height), now)
        change = math.hypot(cmd.forward_m_s - prev[0], cmd.right_m_s - prev[1])
        prev = (cmd.forward_m_s, cmd.right_m_s)
        if box is not None:
            session.submit(cmd, stamp=now)
        err = math.hypot(target[0] - st.position_ned_m[0], target[1] - st.position_ned_m[1])
        out.append((t, err, box is not None, change))
        await asyncio.sleep(1.0 / 30.0)
    return out
