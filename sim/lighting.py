"""Sunlight on the ground: cloud shadows and a sweeping sun/shade edge, as a brightness factor per pixel.

Frames: local NED metres (the ground is d = 0); brightness 1.0 is full sun, the factor multiplies the
rendered radiance (sim/sensor.py). Everything in view is lit as the ground point its ray meets (elements
lie on the ground; an occluder panel above it gets the light of the ground behind it, a small error).
Pure functions of time and the seed: the same scenario gives the same shadows at the same t.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from sim.camera import CameraPose, PinholeCamera
from sim.scenario import CloudSpec, LightingSpec, ShadeSpec

GRID_STEP_PX = 16  # light is evaluated on a grid this coarse and interpolated (penumbrae span >= 40 px)


def _triangle(s: float, length: float) -> float:
    """Ping-pong position in [-length/2, length/2] after travelling s (0 at s = 0, going +)."""
    if length <= 0.0:
        return 0.0
    p = (s + length / 2.0) % (2.0 * length)
    return (p if p < length else 2.0 * length - p) - length / 2.0


class Lighting:
    """Brightness of the sunlight on the ground, in [min_brightness, 1].

    Args:
        spec: the scenario's lighting.
        seed: added to the clouds' seed (tar-sim --seed).
    """

    def __init__(self, spec: LightingSpec, seed: int = 0) -> None:
        self.spec = spec
        self._centres = np.zeros((0, 2))
        if spec.clouds is not None:
            rng = np.random.default_rng(spec.clouds.seed + seed)
            self._centres = rng.uniform(-0.5, 0.5, (spec.clouds.count, 2)) * spec.clouds.period_m

    @property
    def active(self) -> bool:
        """False when the scenario has neither clouds nor shade (the factor is 1 everywhere)."""
        return self.spec.clouds is not None or self.spec.shade is not None

    def at(self, ne_m: np.ndarray, t: float) -> np.ndarray:
        """Brightness factor at N points (Nx2 north, east in m) at time t (s): (N,) float32 in [0, 1]."""
        ne = np.asarray(ne_m, np.float64).reshape(-1, 2)
        light = np.ones(len(ne))
        if self.spec.clouds is not None:
            light *= _clouds(self.spec.clouds, self._centres, ne, t)
        if self.spec.shade is not None:
            light *= _shade(self.spec.shade, ne, t)
        return np.maximum(light, self.spec.min_brightness).astype(np.float32)

    def image(self, camera: PinholeCamera, pose: CameraPose, t: float) -> np.ndarray | None:
        """HxW float32 brightness factor of each pixel's ground point (1 above the horizon), or None when
        the scenario has no lighting changes."""
        if not self.active:
            return None
        w, h = camera.width, camera.height
        grid = _grid(w, h)
        pts, ok = camera.back_project(pose, grid.reshape(-1, 2))
        light = np.where(ok, self.at(pts[:, :2], t), 1.0).astype(np.float32).reshape(grid.shape[:2])
        return cv2.resize(light, (w, h), interpolation=cv2.INTER_LINEAR)


@functools.cache
def _grid(width: int, height: int) -> np.ndarray:
    """R x C x 2 pixel positions (x, y) of the coarse lighting grid, corners included."""
    xs = np.linspace(0.0, width - 1.0, math.ceil(width / GRID_STEP_PX) + 1)
    ys = np.linspace(0.0, height - 1.0, math.ceil(height / GRID_STEP_PX) + 1)
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def _clouds(spec: CloudSpec, centres: np.ndarray, ne: np.ndarray, t: float) -> np.ndarray:
    """Cloud factor (N,): 1 - (1 - brightness) x coverage, coverage in [0, 1] from Gaussian blobs that
    tile the plane with period period_m (the nearest copy of each blob counts)."""
    d = math.radians(spec.direction_deg)
    drift = spec.speed_m_s * t * np.array([math.cos(d), math.sin(d)])
    rel = ne[:, None, :] - (centres[None, :, :] + drift)
    rel -= spec.period_m * np.round(rel / spec.period_m)
    cover = np.exp(-np.sum(rel * rel, axis=2) / (2.0 * spec.size_m**2)).sum(axis=1)
    return 1.0 - (1.0 - spec.brightness) * np.clip(cover, 0.0, 1.0)


def _shade(spec: ShadeSpec, ne: np.ndarray, t: float) -> np.ndarray:
    """Shade factor (N,): brightness beyond the moving edge, 1 before it, a smoothstep penumbra between."""
    d = math.radians(spec.direction_deg)
    normal = np.array([math.cos(d), math.sin(d)])
    edge = _triangle(spec.speed_m_s * t, spec.travel_m)
    x = (ne - np.asarray(spec.center)) @ normal - edge  # > 0: beyond the edge, in the shade
    u = np.clip(x / spec.softness_m + 0.5, 0.0, 1.0)
    shade = u * u * (3.0 - 2.0 * u)
    return 1.0 - (1.0 - spec.brightness) * shade
