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
    polyline: a closed loop through `points` (offsets from `center`, m) like a ground robot driving
        waypoints: from each corner it speeds up at `accel_m_s2` to `speed_m_s`, brakes to stand still at
        the next corner, stands `stop_s` there and turns sharply onto the next leg.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

MotionKind = Literal["static", "line", "sine", "circle", "figure8", "stop_and_go", "polyline"]


class MotionSpec(BaseModel):
    """How a target moves. Units: metres, seconds, degrees (from north, clockwise)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: MotionKind = "static"
    center: tuple[float, float] = (0.0, 0.0)
    speed_m_s: float = Field(default=0.5, ge=0.0, le=20.0)
    heading_deg: float = 0.0
    length_m: float = Field(default=10.0, gt=0.0, le=10_000.0)
    amplitude_m: float = Field(default=2.0, ge=0.0, le=1_000.0)
    wavelength_m: float = Field(default=8.0, gt=0.0, le=10_000.0)
    radius_m: float = Field(default=3.0, gt=0.0, le=1_000.0)
    go_s: float = Field(default=4.0, gt=0.0, le=3_600.0)
    stop_s: float = Field(default=2.0, ge=0.0, le=3_600.0)
    phase_s: float = 0.0
    points: tuple[tuple[float, float], ...] = ()
    accel_m_s2: float = Field(default=1.5, gt=0.0, le=50.0)

    @model_validator(mode="after")
    def _polyline_points(self) -> MotionSpec:
        if self.kind == "polyline":
            if len(self.points) < 2:
                raise ValueError("a polyline needs at least 2 points")
            if self.speed_m_s <= 0.0 or min(_leg_lengths(self.points)) < 1e-6:
                raise ValueError("a polyline needs speed_m_s > 0 and distinct consecutive points")
        return self


def _leg_lengths(points: tuple[tuple[float, float], ...]) -> list[float]:
    """Lengths (m) of the closed loop's legs: points[i] -> points[i + 1], the last back to the first."""
    return [math.dist(p, points[(i + 1) % len(points)]) for i, p in enumerate(points)]


def _leg_distance(length: float, v: float, a: float, t: float) -> tuple[float, float]:
    """(distance done after t s on a leg of `length` m driven from rest to rest, the leg's driving time s):
    a trapezoidal speed profile (accelerate at a, cruise at v, brake at a), triangular on short legs."""
    if length >= v * v / a:
        t_acc, v_top = v / a, v
    else:
        v_top = math.sqrt(a * length)
        t_acc = v_top / a
    t_cruise = (length - v_top * t_acc) / v_top
    total = 2.0 * t_acc + t_cruise
    t = min(max(t, 0.0), total)
    if t < t_acc:
        return 0.5 * a * t * t, total
    if t < t_acc + t_cruise:
        return 0.5 * v_top * t_acc + v_top * (t - t_acc), total
    left = total - t
    return length - 0.5 * a * left * left, total


def _polyline_distance(spec: MotionSpec, t: float) -> float:
    legs = _leg_lengths(spec.points)
    times = [_leg_distance(L, spec.speed_m_s, spec.accel_m_s2, math.inf)[1] + spec.stop_s for L in legs]
    k, r = divmod(t, sum(times))
    s = k * sum(legs)
    for length, leg_t in zip(legs, times, strict=True):
        if r < leg_t:
            return s + _leg_distance(length, spec.speed_m_s, spec.accel_m_s2, r)[0]
        s, r = s + length, r - leg_t
    return s


def _polyline_point(spec: MotionSpec, s: float) -> tuple[float, float]:
    legs = _leg_lengths(spec.points)
    s %= sum(legs)
    for i, length in enumerate(legs):
        if s <= length or i == len(legs) - 1:
            (n0, e0), (n1, e1) = spec.points[i], spec.points[(i + 1) % len(legs)]
            f = min(s / length, 1.0)
            return spec.center[0] + n0 + f * (n1 - n0), spec.center[1] + e0 + f * (e1 - e0)
        s -= length
    raise AssertionError("unreachable")


def distance_at(spec: MotionSpec, t: float) -> float:
    """Distance travelled along the path at time t (s), in metres."""
    tt = t + spec.phase_s
    if spec.kind == "polyline":
        return _polyline_distance(spec, tt)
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
    if spec.kind == "polyline":
        return _polyline_point(spec, s)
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
