"""A software geofence: a cylinder around home (radius, min/max altitude) in the local NED frame.

`limit()` cuts the outward part of a velocity command near the boundary with a braking curve: the outward
speed allowed at distance s inside the soft boundary (boundary - margin) is sqrt(2 * brake * s), so a vehicle
that decelerates at `brake` stops before the soft boundary; the margin absorbs the vehicle's response lag.
`breach()` says whether the vehicle is outside the fence (the offboard session then stops and holds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from server.flight.types import PositionNed, VelocityCommand


def body_to_ned(cmd: VelocityCommand, yaw_deg: float) -> tuple[float, float, float]:
    """Body FRD velocity -> local NED (north, east, down), m/s, for a vehicle heading yaw_deg."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return cmd.forward_m_s * c - cmd.right_m_s * s, cmd.forward_m_s * s + cmd.right_m_s * c, cmd.down_m_s


def ned_to_body(v: tuple[float, float, float], yaw_deg: float, yawspeed_deg_s: float) -> VelocityCommand:
    """Local NED velocity -> body FRD command (the inverse of body_to_ned), keeping a yaw rate."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return VelocityCommand(v[0] * c + v[1] * s, -v[0] * s + v[1] * c, v[2], yawspeed_deg_s)


@dataclass(frozen=True)
class Geofence:
    """Cylinder around home.

    Attributes:
        radius_m: maximum horizontal distance from home, m.
        min_alt_m / max_alt_m: altitude band above home, m (positive up).
        home: home in local NED, m.
        margin_m: horizontal soft-boundary margin, m.
        alt_margin_m: vertical soft-boundary margin, m.
        brake_m_s2: deceleration assumed by the braking curve, m/s^2.
    """

    radius_m: float
    min_alt_m: float
    max_alt_m: float
    home: PositionNed = field(default_factory=PositionNed)
    margin_m: float = 1.5
    alt_margin_m: float = 0.5
    brake_m_s2: float = 1.0

    def altitude_m(self, p: PositionNed) -> float:
        return self.home.down_m - p.down_m

    def distance_m(self, p: PositionNed) -> float:
        return math.hypot(p.north_m - self.home.north_m, p.east_m - self.home.east_m)

    def breach(self, p: PositionNed) -> str | None:
        """A one-line reason when p is outside the fence, else None."""
        r, alt = self.distance_m(p), self.altitude_m(p)
        if r > self.radius_m:
            return f"{r:.1f} m from home (fence {self.radius_m:g} m)"
        if alt > self.max_alt_m:
            return f"altitude {alt:.1f} m above the {self.max_alt_m:g} m ceiling"
        if alt < self.min_alt_m:
            return f"altitude {alt:.1f} m below the {self.min_alt_m:g} m floor"
        return None

    def limit(self, p: PositionNed, v: tuple[float, float, float]) -> tuple[float, float, float]:
        """Cut the components of an NED velocity v (m/s) that push outward near the boundary."""
        n, e, d = v
        rn, re = p.north_m - self.home.north_m, p.east_m - self.home.east_m
        r = math.hypot(rn, re)
        if r > 1e-6:
            un, ue = rn / r, re / r
            outward = n * un + e * ue
            allowed = _braking_speed(self.radius_m - self.margin_m - r, self.brake_m_s2)
            if outward > allowed:
                n, e = n - (outward - allowed) * un, e - (outward - allowed) * ue
        alt = self.altitude_m(p)
        up_allowed = _braking_speed(self.max_alt_m - self.alt_margin_m - alt, self.brake_m_s2)
        down_allowed = _braking_speed(alt - self.min_alt_m - self.alt_margin_m, self.brake_m_s2)
        d = min(max(d, -up_allowed), down_allowed)
        return n, e, d


def _braking_speed(distance_m: float, brake_m_s2: float) -> float:
    return math.sqrt(2.0 * brake_m_s2 * distance_m) if distance_m > 0.0 else 0.0
