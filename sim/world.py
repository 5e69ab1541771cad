"""The simulated world: a textured ground plane and textured planar quads (targets, distractors, occluders).

Frames: local NED, metres; the ground is the plane d = 0 and a quad at height h lies in the plane d = -h.
Textures are generated at run time from what the installed packages bundle (no downloads): AprilTag 36h11
markers from cv2.aruco, photographs from scikit-image's bundled data (grass, gravel, brick, coffee, chelsea).
Images are RGB (HxWx3 uint8), or grey (HxW uint8) when the world is built with `grayscale=True`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Literal

import cv2
import numpy as np

from sim.motion import pose_at
from sim.scenario import ElementSpec, OccluderSpec, Scenario

Role = Literal["target", "distractor", "occluder"]

# Default tints that give the bundled grey ground photos a natural colour (RGB gains).
_TINTS: dict[str, tuple[float, float, float]] = {
    "grass": (0.62, 0.82, 0.45),
    "gravel": (0.95, 0.9, 0.82),
    "brick": (1.0, 0.72, 0.6),
}
# Ellipses (centre x, y, semi-axes a, b, angle deg) that cut each photo's object out of its background.
_PHOTO_CUTS: dict[str, tuple[int, int, int, int, float]] = {
    "coffee": (278, 225, 197, 160, 0.0),
    "chelsea": (212, 150, 178, 150, 0.0),
}


@dataclass(frozen=True)
class Texture:
    """A texture as a mipmap pyramid.

    Attributes:
        levels: levels[0] is full resolution, each next one half the size; HxWx3 (RGB) or HxW (grey) uint8.
        alphas: matching HxW uint8 coverage masks (255 = opaque), or None for a fully opaque texture.
    """

    levels: tuple[np.ndarray, ...]
    alphas: tuple[np.ndarray, ...] | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of level 0 in pixels."""
        return int(self.levels[0].shape[1]), int(self.levels[0].shape[0])

    def level_for(self, scale: float, nearest: bool = False) -> int:
        """Mipmap level for drawing at `scale` (output px per level-0 texel).

        The coarsest level with at least one texel per output pixel, or with `nearest` the level whose
        texel size is nearest the pixel's (0.7 to 1.4 texels per pixel: cheaper, slightly softer).
        """
        if scale <= 0.0 or not math.isfinite(scale):
            return len(self.levels) - 1
        exact = -math.log2(scale)
        return int(np.clip(round(exact) if nearest else math.floor(exact), 0, len(self.levels) - 1))


def make_texture(image: np.ndarray, alpha: np.ndarray | None = None, min_side: int = 4) -> Texture:
    """Build a Texture pyramid (cv2.pyrDown) from an HxW(x3) uint8 image and optional HxW alpha."""
    levels, alphas = [image], [alpha] if alpha is not None else None
    while min(levels[-1].shape[:2]) // 2 >= min_side:
        levels.append(cv2.pyrDown(levels[-1]))
        if alphas is not None:
            alphas.append(cv2.pyrDown(alphas[-1]))
    return Texture(tuple(levels), tuple(alphas) if alphas is not None else None)


def apriltag_image(tag_id: int, cell_px: int = 16) -> np.ndarray:
    """AprilTag 36h11 marker `tag_id` with a one-cell white border: (10*cell_px)^2 uint8 grey."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, tag_id, 8 * cell_px)
    return cv2.copyMakeBorder(marker, cell_px, cell_px, cell_px, cell_px, cv2.BORDER_CONSTANT, value=255)


@cache
def _skimage_photo(name: str) -> np.ndarray:
    import skimage.data

    img = getattr(skimage.data, name)()
    return np.ascontiguousarray(img if img.ndim == 3 else np.dstack([img] * 3))


def photo_image(name: str, hue_shift_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A photographed object cut out of its photo: (HxWx3 uint8 RGB, HxW uint8 alpha), cropped to it."""
    cx, cy, a, b, ang = _PHOTO_CUTS[name]
    rgb = _skimage_photo(name)
    alpha = np.zeros(rgb.shape[:2], np.uint8)
    cv2.ellipse(alpha, (cx, cy), (a, b), ang, 0, 360, 255, -1, cv2.LINE_AA)
    x, y, w, h = cv2.boundingRect(alpha)
    rgb, alpha = rgb[y : y + h, x : x + w], alpha[y : y + h, x : x + w]
    if hue_shift_deg:
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(np.int32) + round(hue_shift_deg / 2.0)) % 180).astype(np.uint8)
        rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.ascontiguousarray(rgb), np.ascontiguousarray(alpha)


def ground_tile(texture: str, tint: tuple[float, float, float] | None = None) -> np.ndarray:
    """A seamless tile of a bundled ground photo: the photo mirrored 2x2, tinted; 2Hx2Wx3 uint8 RGB."""
    grey = _skimage_photo(texture)[..., 0]
    gains = np.asarray(tint if tint is not None else _TINTS[texture], np.float32)
    rgb = np.clip(grey[..., None].astype(np.float32) * gains, 0, 255).astype(np.uint8)
    top = np.hstack([rgb, rgb[:, ::-1]])
    return np.ascontiguousarray(np.vstack([top, top[::-1]]))


def _to_grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


@dataclass(frozen=True)
class Quad:
    """A textured planar quad placed in the world at one instant.

    Attributes:
        corners_ned: 4x3 float64 NED corners (m) of the texture's top-left, top-right, bottom-right,
            bottom-left.
        texture: what is painted on it.
        height_m: height above the ground (painter's order: lower first).
        role: target, distractor or occluder.
    """

    corners_ned: np.ndarray
    texture: Texture
    height_m: float
    role: Role


def quad_corners(
    n: float, e: float, yaw_deg: float, width_m: float, length_m: float, height_m: float = 0.0
) -> np.ndarray:
    """4x3 NED corners of a horizontal rectangle whose texture top points along yaw (deg from north)."""
    y = math.radians(yaw_deg)
    up = np.array([math.cos(y), math.sin(y), 0.0]) * (length_m / 2.0)
    right = np.array([-math.sin(y), math.cos(y), 0.0]) * (width_m / 2.0)
    c = np.array([n, e, -height_m])
    return np.stack([c + up - right, c + up + right, c - up + right, c - up - right])


class World:
    """Everything the camera can see, as functions of time.

    Args:
        scenario: the validated scenario.
        grayscale: build grey textures (the renderer then works on one channel).
    """

    def __init__(self, scenario: Scenario, grayscale: bool = False) -> None:
        self.scenario = scenario
        self.grayscale = grayscale
        g = scenario.ground
        tile = self._colour(ground_tile(g.texture, g.tint))
        self.ground = make_texture(tile, min_side=16)
        self.ground_px_per_m = tile.shape[1] / (2.0 * g.tile_m)
        self.extent_m = g.extent_m
        self.outside_value = self._fill(g.outside_rgb)
        self.sky_value = self._fill(scenario.camera.sky_rgb)
        self._target_tex = self._element_texture(scenario.target)
        self._distractor_tex = [self._element_texture(d) for d in scenario.distractors]
        self._occluder_tex = [self._occluder_texture(o) for o in scenario.occluders]

    def _colour(self, rgb: np.ndarray) -> np.ndarray:
        return _to_grey(rgb) if self.grayscale else rgb

    def _fill(self, rgb: tuple[int, int, int]) -> tuple[int, ...]:
        if self.grayscale:
            return (round(0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]),)
        return tuple(int(v) for v in rgb)

    def _element_texture(self, spec: ElementSpec) -> Texture:
        if spec.kind == "apriltag":
            grey = apriltag_image(spec.tag_id)
            return make_texture(grey if self.grayscale else np.dstack([grey] * 3))
        rgb, alpha = photo_image(spec.photo, spec.hue_shift_deg)
        return make_texture(self._colour(rgb), alpha)

    def _occluder_texture(self, spec: OccluderSpec) -> Texture:
        w_m, l_m = spec.size_m
        px = (max(8, round(96 * w_m)), max(8, round(96 * l_m)))
        img: np.ndarray
        if spec.texture == "plain":
            img = np.full((px[1], px[0], 3), 70, np.uint8)
        else:
            tile = ground_tile(spec.texture, (0.8, 0.8, 0.8) if spec.texture != "brick" else None)
            img = cv2.resize(
                tile[: tile.shape[0] // 2, : tile.shape[1] // 2], px, interpolation=cv2.INTER_AREA
            )
        return make_texture(self._colour(img))

    def target_pose(self, t: float) -> tuple[float, float, float]:
        """(north_m, east_m, yaw_deg) of the target at time t (s)."""
        return _element_pose(self.scenario.target, t)

    def target_quad(self, t: float) -> Quad:
        """The target's quad at time t (s)."""
        return _element_quad(self.scenario.target, self._target_tex, t, "target")

    def distractor_quads(self, t: float) -> list[Quad]:
        """The distractors' quads at time t (s), in the scenario's order (a distractor's id is its index)."""
        return [
            _element_quad(spec, tex, t, "distractor")
            for spec, tex in zip(self.scenario.distractors, self._distractor_tex, strict=True)
        ]

    def quads(self, t: float, camera_ned: np.ndarray) -> list[Quad]:
        """All quads at time t (s) in painter's order (by height; the target above same-height distractors).

        Args:
            t: scenario time, s.
            camera_ned: (3,) camera position NED (m), for occluders anchored on the line of sight.
        """
        out = self.distractor_quads(t)
        out.append(self.target_quad(t))
        tn, te, _ = self.target_pose(t)
        for spec, tex in zip(self.scenario.occluders, self._occluder_tex, strict=True):
            corners = occluder_corners(spec, t, np.array([tn, te, 0.0]), camera_ned)
            if corners is not None:
                out.append(Quad(corners, tex, spec.height_m, "occluder"))
        return sorted(out, key=lambda q: q.height_m)  # stable: keeps the target after its distractors


def _element_pose(spec: ElementSpec, t: float) -> tuple[float, float, float]:
    n, e, heading = pose_at(spec.motion, t)
    return n, e, (spec.yaw_deg + (heading if spec.face_motion else 0.0)) % 360.0


def _element_quad(spec: ElementSpec, tex: Texture, t: float, role: Role) -> Quad:
    n, e, yaw = _element_pose(spec, t)
    w, h = tex.size
    width_m = spec.size_m if w >= h else spec.size_m * w / h
    length_m = spec.size_m if h >= w else spec.size_m * h / w
    return Quad(quad_corners(n, e, yaw, width_m, length_m, 0.0), tex, 0.0, role)


def occluder_corners(
    spec: OccluderSpec, t: float, target_ned: np.ndarray, camera_ned: np.ndarray
) -> np.ndarray | None:
    """4x3 NED corners of an occluder at time t (s), or None between sweeps (see OccluderSpec)."""
    since = t - spec.start_s
    if since < 0.0:
        return None
    local = since % spec.period_s if spec.period_s > 0.0 else since
    if local >= spec.sweep_s:
        return None
    anchor = target_ned[:2].astype(np.float64)
    cam_h = -float(camera_ned[2])
    if spec.anchor == "line_of_sight" and cam_h > spec.height_m:
        f = (cam_h - spec.height_m) / cam_h  # fraction of the way from the camera to the target
        anchor = camera_ned[:2] + f * (target_ned[:2] - camera_ned[:2])
    d = math.radians(spec.direction_deg)
    offset = (local / spec.sweep_s - 0.5) * spec.travel_m
    n = float(anchor[0]) + offset * math.cos(d)
    e = float(anchor[1]) + offset * math.sin(d)
    return quad_corners(n, e, spec.direction_deg, spec.size_m[0], spec.size_m[1], spec.height_m)
