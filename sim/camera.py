"""The drone's pinhole camera and a renderer of the world by planar homographies.

Frames: world local NED (metres); body FRD; camera OpenCV (+X right, +Y down, +Z forward along the optical
axis). The camera is mounted on the body with pitch `tilt_deg` about the body's right axis (-90: straight
down, image top towards the drone's nose). Pixels: x right, y down, OpenCV's convention (pixel (0, 0)'s
centre at 0.0); boxes are XYXY pixels clipped to [0, W-1] x [0, H-1].

Each planar element is drawn with one cv2.warpPerspective: the ground as a homography of a crop of its tiled
texture (a mipmap level matched to the on-screen scale), then the quads from the lowest to the highest
(painter's order is exact for horizontal planes below the camera), then sky above the horizon, motion blur
and noise. Grey worlds are rendered on one channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from sim.scenario import CameraSpec
from sim.world import Quad, World

if TYPE_CHECKING:
    from sim.lens import Lens


@dataclass(frozen=True)
class DronePose:
    """The vehicle's pose: NED position (m) and attitude (deg; yaw from north, clockwise)."""

    n: float
    e: float
    d: float
    yaw_deg: float
    roll_deg: float = 0.0
    pitch_deg: float = 0.0


@dataclass(frozen=True)
class CameraPose:
    """Extrinsics: `R` 3x3 rotates NED vectors into the camera frame; `C` (3,) camera centre NED (m)."""

    R: np.ndarray
    C: np.ndarray


@dataclass(frozen=True)
class View:
    """What the camera sees of the target at one instant (the truth record's image part).

    Attributes:
        target_box: XYXY pixels of the target's projected corners, clipped to the image; None when no part
            of the target is in the image (it is still given while an occluder covers the target).
        visible: visible_fraction >= the camera's visible_min_fraction.
        visible_fraction: share of the target's projected area inside the image and not covered by an
            occluder, in [0, 1].
        target_ned: (n, e, d) of the target's centre, metres.
        target_yaw_deg: the target's yaw, degrees from north.
    """

    target_box: tuple[float, float, float, float] | None
    visible: bool
    visible_fraction: float
    target_ned: tuple[float, float, float]
    target_yaw_deg: float


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Columns: the camera's +X, +Y, +Z expressed in body FRD when the camera looks straight ahead (tilt 0).
_BODY_FROM_CAM0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def ned_from_body(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """3x3 rotation of body FRD vectors into NED (aerospace Z-Y-X: yaw, then pitch, then roll)."""
    return _rz(math.radians(yaw_deg)) @ _ry(math.radians(pitch_deg)) @ _rx(math.radians(roll_deg))


class PinholeCamera:
    """Pinhole intrinsics and extrinsics of the drone's camera.

    Args:
        spec: size (px), horizontal fov (deg), tilt (deg) and mount offset (m, body down).
    """

    def __init__(self, spec: CameraSpec) -> None:
        self.spec = spec
        self.width, self.height = spec.width, spec.height
        f = (spec.width / 2.0) / math.tan(math.radians(spec.hfov_deg) / 2.0)
        self.K = np.array([[f, 0.0, (spec.width - 1) / 2.0], [0.0, f, (spec.height - 1) / 2.0], [0, 0, 1.0]])
        self.K_inv = np.linalg.inv(self.K)
        self._body_from_cam = _ry(math.radians(spec.tilt_deg)) @ _BODY_FROM_CAM0

    def pose(self, drone: DronePose) -> CameraPose:
        """Camera extrinsics for a drone pose (the camera never goes below 2 cm above the ground)."""
        r_nb = ned_from_body(drone.yaw_deg, drone.pitch_deg, drone.roll_deg)
        c = np.array([drone.n, drone.e, drone.d]) + r_nb @ np.array([0.0, 0.0, self.spec.mount_down_m])
        c[2] = min(c[2], -0.02)
        return CameraPose((r_nb @ self._body_from_cam).T, c)

    def project(self, pose: CameraPose, points_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 NED points (m) -> (Nx2 float64 pixels, N depths along the optical axis in m)."""
        cam = (np.asarray(points_ned, np.float64) - pose.C) @ pose.R.T
        z = cam[:, 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        uv = (cam[:, :2] / safe[:, None]) @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, z

    def rays(self, pose: CameraPose, pixels: np.ndarray) -> np.ndarray:
        """NED directions (Nx3, not normalised) of the rays through Nx2 pixels."""
        px = np.asarray(pixels, np.float64).reshape(-1, 2)
        h = np.hstack([px, np.ones((len(px), 1))])
        return h @ (pose.R.T @ self.K_inv).T

    def back_project(
        self, pose: CameraPose, pixels: np.ndarray, height_m: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Intersect the rays through Nx2 pixels with the plane d = -height_m.

        Returns:
            (Nx3 NED points in m, N bools: the ray meets the plane in front of the camera).
        """
        r = self.rays(pose, pixels)
        rd = np.where(np.abs(r[:, 2]) < 1e-12, 1e-12, r[:, 2])
        lam = (-height_m - pose.C[2]) / rd
        return pose.C + lam[:, None] * r, lam > 0

    def plane_homography(self, pose: CameraPose, height_m: float = 0.0) -> np.ndarray:
        """3x3 homography mapping [n, e, 1] on the plane d = -height_m (m) to homogeneous pixels."""
        t = pose.R @ (np.array([0.0, 0.0, -height_m]) - pose.C)
        return self.K @ np.column_stack([pose.R[:, 0], pose.R[:, 1], t])

    def horizon_line(self, pose: CameraPose) -> np.ndarray:
        """(a, b, c): a*x + b*y + c > 0 exactly for pixels whose ray points below the horizon."""
        return (pose.R.T @ self.K_inv)[2]


def clip_polygon(poly: np.ndarray, line: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """Sutherland-Hodgman: keep the part of an Nx2 polygon where line . [x, y, 1] >= offset."""
    out: list[np.ndarray] = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp = line[0] * p[0] + line[1] * p[1] + line[2] - offset
        fq = line[0] * q[0] + line[1] * q[1] + line[2] - offset
        if fp >= 0:
            out.append(p)
        if (fp >= 0) != (fq >= 0):
            out.append(p + (q - p) * (fp / (fp - fq)))
    return np.array(out, np.float64).reshape(-1, 2)


def polygon_area(poly: np.ndarray) -> float:
    """Area (shoelace) of an Nx2 polygon, in squared units of its coordinates."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))


def _fixed_point(poly: np.ndarray) -> np.ndarray:
    """Nx2 pixels -> int32 with 4 fractional bits (cv2 drawing `shift=4`)."""
    return np.round(np.asarray(poly) * 16).astype(np.int32)


def projected_box(uv: np.ndarray, width: int, height: int) -> tuple[float, float, float, float] | None:
    """Bounding box of Nx2 pixels clipped to the image, or None when it misses the image."""
    x0, y0 = np.maximum(uv.min(axis=0), 0.0)
    x1, y1 = np.minimum(uv.max(axis=0), [width - 1.0, height - 1.0])
    if x1 <= x0 or y1 <= y0:
        return None
    return float(x0), float(y0), float(x1), float(y1)


class Renderer:
    """Renders the world through the camera and measures what it sees of the target.

    Args:
        world: the world (its grey/RGB choice decides the channels rendered).
        camera: the camera.
        seed: seed of the noise generator (renders are deterministic for a seed and a pose sequence).
    """

    _MAX_CROP_PX = 2048

    def __init__(self, world: World, camera: PinholeCamera, seed: int = 0) -> None:
        self.world, self.camera = world, camera
        self._channels = 1 if world.grayscale else 3
        self._rng = np.random.default_rng(seed)
        self._noise = self._noise_bank(camera.spec.noise_std, 8)
        self._prev: tuple[float, CameraPose] | None = None
        reps = (2, 2) if self._channels == 1 else (2, 2, 1)
        self._ground_2x2 = [np.tile(level, reps) for level in world.ground.levels]

    def reset(self) -> None:
        """Forget the previous pose (motion blur restarts)."""
        self._prev = None

    def _noise_bank(self, std: float, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
        if std <= 0.0:
            return []
        shape = (self.camera.height, self.camera.width, self._channels)
        bank = []
        for _ in range(count):
            n = self._rng.normal(0.0, std, shape).round().clip(-255, 255)
            bank.append((np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)))
        return bank

    def render(self, drone: DronePose, t: float) -> tuple[np.ndarray, View]:
        """Render the frame at scenario time t (s) from a drone pose.

        Returns:
            (HxWx3 uint8 RGB image (equal channels when grey), the View of the target).
        """
        pose = self.camera.pose(drone)
        img = self._blur(self.radiance(pose, t), pose, t)
        if self._noise:
            pos, neg = self._noise[int(self._rng.integers(len(self._noise)))]
            img = cv2.subtract(cv2.add(img, pos.reshape(img.shape)), neg.reshape(img.shape))
        self._prev = (t, pose)
        view = view_of(self.world, self.camera, pose, t)
        return (cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img), view

    def radiance(self, pose: CameraPose, t: float) -> np.ndarray:
        """The scene alone (no blur, no noise) at time t (s): HxW (grey world) or HxWx3 uint8 RGB."""
        img = self._draw_ground(pose)
        for quad in self.world.quads(t, pose.C):
            self._draw_quad(img, pose, quad)
        self._draw_sky(img, pose)
        return img

    def observe(self, drone: DronePose, t: float) -> View:
        """The View of the target at time t (s) without rendering an image."""
        return view_of(self.world, self.camera, self.camera.pose(drone), t)

    def _draw_ground(self, pose: CameraPose) -> np.ndarray:
        cam, world = self.camera, self.world
        w, h = cam.width, cam.height
        img = np.empty((h, w) if self._channels == 1 else (h, w, 3), np.uint8)
        rect = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
        cam_h = -pose.C[2]
        far_m = 2.0 * world.extent_m + 4.0 * cam_h
        ray_max = float(np.linalg.norm(cam.K_inv @ np.array([w, h, 1.0])))
        poly = clip_polygon(rect, cam.horizon_line(pose), cam_h * ray_max / far_m)
        pts = cam.back_project(pose, poly)[0] if len(poly) >= 3 else np.zeros((1, 3))
        half = world.extent_m / 2.0
        n0, e0 = np.maximum(pts[:, :2].min(axis=0), -half)
        n1, e1 = np.minimum(pts[:, :2].max(axis=0), half)
        if len(poly) < 3 or n1 <= n0 or e1 <= e0:
            img[...] = world.outside_value if self._channels == 3 else world.outside_value[0]
            return img
        H = cam.plane_homography(pose)
        level = self._ground_level(pose, H, poly, (n1 - n0, e1 - e0))
        p = world.ground_px_per_m / 2**level
        r0, r1 = math.floor(-n1 * p), math.ceil(-n0 * p)
        c0, c1 = math.floor(e0 * p), math.ceil(e1 * p)
        crop = self._ground_crop(level, r0, r1, c0, c1)
        # crop pixel (x, y) -> ground (n, e): texel centres, rows growing southwards.
        A = np.array([[0.0, -1.0 / p, -(r0 + 0.5) / p], [1.0 / p, 0.0, (c0 + 0.5) / p], [0.0, 0.0, 1.0]])
        cv2.warpPerspective(
            crop, H @ A, (w, h), img, cv2.INTER_LINEAR, cv2.BORDER_CONSTANT, world.outside_value
        )
        return img

    def _ground_crop(self, level: int, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Texels [r0, r1) x [c0, c1) of the periodic ground: a view when it spans at most one period."""
        period = self.world.ground.levels[level]
        ph, pw = period.shape[:2]
        if r1 - r0 <= ph and c1 - c0 <= pw:
            twice = self._ground_2x2[level]  # the period repeated 2x2: any window of one period is a slice
            return twice[r0 % ph : r0 % ph + r1 - r0, c0 % pw : c0 % pw + c1 - c0]
        rows, cols = np.arange(r0, r1) % ph, np.arange(c0, c1) % pw
        return np.take(np.take(period, rows, axis=0), cols, axis=1)

    def _ground_level(
        self, pose: CameraPose, H: np.ndarray, poly: np.ndarray, span_m: tuple[float, float]
    ) -> int:
        """Mipmap level of the ground texture for the on-screen scale at the footprint's centre."""
        cam, ground = self.camera, self.world.ground
        centre = np.array([[(cam.width - 1) / 2.0, (cam.height - 1) / 2.0]])
        g, ok = cam.back_project(pose, centre)
        if not ok[0]:
            g, _ = cam.back_project(pose, poly.mean(axis=0, keepdims=True))
        pts = np.array(
            [[g[0, 0], g[0, 1], 1.0], [g[0, 0] + 1.0, g[0, 1], 1.0], [g[0, 0], g[0, 1] + 1.0, 1.0]]
        )
        q = pts @ H.T
        uv = q[:, :2] / q[:, 2:3]
        px_per_m = 0.5 * (np.linalg.norm(uv[1] - uv[0]) + np.linalg.norm(uv[2] - uv[0]))
        level = ground.level_for(px_per_m / self.world.ground_px_per_m, nearest=True)
        while level < len(ground.levels) - 1 and max(span_m) * self.world.ground_px_per_m / 2**level > (
            self._MAX_CROP_PX
        ):
            level += 1
        return level

    def _draw_quad(self, img: np.ndarray, pose: CameraPose, quad: Quad) -> None:
        cam = self.camera
        uv, z = cam.project(pose, quad.corners_ned)
        if np.any(z <= 0.01):
            return
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 1, [cam.width, cam.height])
        if x1 <= x0 or y1 <= y0:
            return
        tw, th = quad.texture.size
        scale = 0.5 * (np.linalg.norm(uv[1] - uv[0]) / tw + np.linalg.norm(uv[3] - uv[0]) / th)
        level = quad.texture.level_for(float(scale))
        tex = quad.texture.levels[level]
        lh, lw = tex.shape[:2]
        src = np.array([[-0.5, -0.5], [lw - 0.5, -0.5], [lw - 0.5, lh - 0.5], [-0.5, lh - 0.5]], np.float32)
        dst = (uv - [x0, y0]).astype(np.float32)
        M = cv2.getPerspectiveTransform(src, dst)
        size = (int(x1 - x0), int(y1 - y0))
        warped = cv2.warpPerspective(tex, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if quad.texture.alphas is not None:
            alpha = cv2.warpPerspective(quad.texture.alphas[level], M, size, flags=cv2.INTER_LINEAR)
        else:
            alpha = np.zeros((size[1], size[0]), np.uint8)
            cv2.fillConvexPoly(alpha, _fixed_point(dst), 255, cv2.LINE_AA, 4)
        roi = img[y0:y1, x0:x1]
        a = alpha.astype(np.uint16) if roi.ndim == 2 else alpha.astype(np.uint16)[..., None]
        roi[...] = ((warped.astype(np.uint16) * a + roi.astype(np.uint16) * (255 - a) + 127) // 255).astype(
            np.uint8
        )

    def _draw_sky(self, img: np.ndarray, pose: CameraPose) -> None:
        w, h = self.camera.width, self.camera.height
        rect = np.array([[-1, -1], [w, -1], [w, h], [-1, h]], np.float64)
        sky = clip_polygon(rect, -self.camera.horizon_line(pose))
        if len(sky) >= 3:
            value = self.world.sky_value if self._channels == 3 else self.world.sky_value[0]
            cv2.fillPoly(img, [_fixed_point(sky)], value, cv2.LINE_AA, 4)

    def _blur(self, img: np.ndarray, pose: CameraPose, t: float) -> np.ndarray:
        """Smear along the image motion of the centre's ground point during the exposure."""
        spec = self.camera.spec
        if not spec.motion_blur or self._prev is None or t <= self._prev[0]:
            return img
        centre = np.array([[(spec.width - 1) / 2.0, (spec.height - 1) / 2.0]])
        g, ok = self.camera.back_project(pose, centre)
        if not ok[0]:
            return img
        before, _ = self.camera.project(self._prev[1], g)
        motion = (centre[0] - before[0]) * spec.exposure_s / (t - self._prev[0])
        length = float(np.hypot(*motion))
        if length < 1.0:
            return img
        k = min(31, 2 * math.ceil(length / 2.0) + 1)
        kernel = np.zeros((k, k), np.float32)
        d = motion / max(length, 1e-9) * min(length, k - 1) / 2.0
        c = (k - 1) / 2.0
        cv2.line(kernel, (round(c - d[0]), round(c - d[1])), (round(c + d[0]), round(c + d[1])), 1.0, 1)
        return cv2.filter2D(img, -1, kernel / kernel.sum())


def view_of(world: World, cam: PinholeCamera, pose: CameraPose, t: float, lens: Lens | None = None) -> View:
    """What `cam` at `pose` sees of the target at time t (s); with a lens, the box is the distorted image's
    (the visible fraction is the pinhole image's)."""
    tn, te, tyaw = world.target_pose(t)
    target = world.target_quad(t)
    uv, z = cam.project(pose, target.corners_ned)
    box = None if np.any(z <= 0.01) else projected_box(uv, cam.width, cam.height)
    if box is None:
        return View(None, False, 0.0, (tn, te, 0.0), tyaw)
    x0, y0 = int(box[0]), int(box[1])
    mask = np.zeros((math.ceil(box[3]) - y0 + 1, math.ceil(box[2]) - x0 + 1), np.uint8)
    cv2.fillConvexPoly(mask, _fixed_point(uv - [x0, y0]), 255, cv2.LINE_8, 4)
    inside = cv2.countNonZero(mask)
    occ = np.zeros_like(mask)
    for quad in world.quads(t, pose.C):
        if quad.role == "occluder" and quad.height_m > target.height_m:
            ouv, oz = cam.project(pose, quad.corners_ned)
            if np.all(oz > 0.01):
                cv2.fillConvexPoly(occ, np.round((ouv - [x0, y0]) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    covered = cv2.countNonZero(cv2.bitwise_and(mask, occ))
    area = 0.5 * abs(float(np.dot(uv[:, 0], np.roll(uv[:, 1], 1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], 1))))
    fraction = float(np.clip((inside - covered) / max(area, 1.0), 0.0, 1.0))
    seen = lens.box(uv) if lens is not None else box
    return View(seen, fraction >= cam.spec.visible_min_fraction, fraction, (tn, te, 0.0), tyaw)
