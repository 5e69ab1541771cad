"""Target motions on the ground plane: pure functions of time.

Every motion is a path parametrised by the distance travelled `s` (metres) plus a schedule `s(t)`, so the
position and heading at time t depend on t alone. Positions are local NED north/east in metres; headings are
degrees from north, clockwise positive (the direction of travel).

Kinds:
    static: stays at `center`.
    line: back and forth along `heading_deg` over `length_m`, centred on `center`.
    sine: like `line` along the axis, with a lateral offset `amplitude_m * sin(2 pi x / wavelength_m)`
        (x = along-axis position); `speed_m_s` is the speed along the axis (like the TAR simulation's target).
    circle: radius `radius_m` around `center`, starting at bearing `heading_deg`, counter-clockwise seen from
        above when speed > 0.
    figure8: a lemniscate of Gerono, half-width `amplitude_m` along `heading_deg`; mean speed `speed_m_s`.
    stop_and_go: `line`, moving for `go_s` then standing for `stop_s`, repeated.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

MotionKind = Literal["static", "line", "sine", "circle", "figure8", "stop_and_go"]


class MotionSpec(BaseModel):
    """How a target moves. Units: metres, seconds, degrees (from north, clockwise)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: MotionKind = "static"
    center: tuple[float, float] = (0.0, 0.0)
    speed_m_s: float = Field(0.5, ge=0.0, le=20.0)
    heading_deg: float = 0.0
    length_m: float = Field(10.0, gt=0.0, le=10_000.0)
    amplitude_m: float = Field(2.0, ge=0.0, le=1_000.0)
    wavelength_m: float = Field(8.0, gt=0.0, le=10_000.0)
    radius_m: float = Field(3.0, gt=0.0, le=1_000.0)
    go_s: float = Field(4.0, gt=0.0, le=3_600.0)
    stop_s: float = Field(2.0, ge=0.0, le=3_600.0)
    phase_s: float = 0.0


def distance_at(spec: MotionSpec, t: float) -> float:
    """Distance travelled along the path at time t (s), in metres."""
    tt = t + spec.phase_s
    if spec.kind != "stop_and_go":
        return spec.speed_m_s * tt
    cycle = spec.go_s + spec.stop_s
    k, r = divmod(tt, cycle)
    return spec.speed_m_s * (k * spec.go_s + min(r, spec.go_s))


def _triangle(s: float, length: float) -> float:
    """Ping-pong position in [-length/2, length/2] after travelling s, starting at 0 going +."""
    p = (s + length / 2.0) % (2.0 * length)
    x = p if p < length else 2.0 * length - p
    return x - length / 2.0


@cache
def _figure8_mean_speed_factor() -> float:
    """Mean of |d/dtheta (sin theta, sin(2 theta)/2)| over a period (dimensionless)."""
    th = np.linspace(0.0, 2.0 * math.pi, 4096, endpoint=False)
    return float(np.mean(np.hypot(np.cos(th), np.cos(2.0 * th))))


def path_point(spec: MotionSpec, s: float) -> tuple[float, float]:
    """Point (north_m, east_m) of the path after travelling s metres."""
    h = math.radians(spec.heading_deg)
    axis = (math.cos(h), math.sin(h))
    perp = (-math.sin(h), math.cos(h))
    along, lateral = 0.0, 0.0
    if spec.kind in ("line", "stop_and_go"):
        along = _triangle(s, spec.length_m)
    elif spec.kind == "sine":
        along = _triangle(s, spec.length_m)
        lateral = spec.amplitude_m * math.sin(2.0 * math.pi * along / spec.wavelength_m)
    elif spec.kind == "circle":
        bearing = h - s / spec.radius_m
        return (
            spec.center[0] + spec.radius_m * math.cos(bearing),
            spec.center[1] + spec.radius_m * math.sin(bearing),
        )
    elif spec.kind == "figure8" and spec.amplitude_m > 0:
        th = s / (spec.amplitude_m * _figure8_mean_speed_factor())
        along = spec.amplitude_m * math.sin(th)
        lateral = 0.5 * spec.amplitude_m * math.sin(2.0 * th)
    n = spec.center[0] + along * axis[0] + lateral * perp[0]
    e = spec.center[1] + along * axis[1] + lateral * perp[1]
    return n, e


def pose_at(spec: MotionSpec, t: float) -> tuple[float, float, float]:
    """The target's (north_m, east_m, heading_deg) at time t (s).

    The heading is the path's direction at the current distance (kept while standing still); a static
    target faces `heading_deg`.
    """
    s = distance_at(spec, t)
    n, e = path_point(spec, s)
    if spec.kind == "static" or spec.speed_m_s == 0.0:
        return n, e, spec.heading_deg % 360.0
    eps = 1e-3
    n0, e0 = path_point(spec, s - eps)
    n1, e1 = path_point(spec, s + eps)
    return n, e, math.degrees(math.atan2(e1 - e0, n1 - n0)) % 360.0
