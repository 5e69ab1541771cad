"""Where a tracked target stands on flat ground, and how it moves: the ray through its box meets the ground.

A target lying on the ground (an AprilTag, a small robot seen from above) is seen as a box in the image. The
ray through the box's centre, rotated by the camera mount and the vehicle's attitude and started at the
vehicle's position, meets the ground plane at the target's position. `GroundTracker` filters these points
with a constant-velocity Kalman filter whose measurement noise is the box-centre pixel noise carried to the
ground through the same projection (metres per pixel grow with range and with obliqueness).

Frames: local NED (north, east, down; metres) from the vehicle's home; the ground is the plane
down = ground_down_m (0: home's level). Body FRD. Camera OpenCV (x right, y down, z along the optical axis).
Pixels x right, y down, principal point ((W-1)/2, (H-1)/2), as in server.flight.attitude. The camera's
optical axis is pitched `camera_pitch_deg` from the body's forward axis (-90: down-looking, image up =
forward; 0: forward-looking) and sits at the vehicle's position (its mount offset is left out). Attitude
in degrees, aerospace Z-Y-X as sim.camera.ned_from_body: NED from body is yaw about down (0 = north,
clockwise), then pitch (> 0 nose up), then roll (> 0 right wing down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server.flight.attitude import body_from_camera, level_from_body, pinhole

_MIN_RAY_DOWN = 1e-9  # the least down component of a unit ray that counts as pointing down to the ground
_MIN_DEPTH_M = 1e-9  # m, the least depth along the optical axis of a point in front of the camera
# 1-sigma of each velocity component (m/s) when the filter (re)starts: the target's motion is unknown.
_START_SPEED_SIGMA_MPS = 5.0


def ned_from_camera(camera_pitch_deg: float, roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """3x3 rotation of camera (OpenCV) vectors into NED: Rz(yaw) @ Ry(pitch) @ Rx(roll) @ body_from_camera."""
    y = math.radians(yaw_deg)
    rz = np.array([[math.cos(y), -math.sin(y), 0.0], [math.sin(y), math.cos(y), 0.0], [0.0, 0.0, 1.0]])
    return rz @ level_from_body(roll_deg, pitch_deg) @ body_from_camera(camera_pitch_deg)


def _ray_matrix(frame_size: tuple[int, int], hfov_deg: float, r_nc: np.ndarray) -> np.ndarray:
    """3x3 mapping a homogeneous pixel [x, y, 1] to the NED direction of its ray (not normalised)."""
    f, cx, cy = pinhole(frame_size, hfov_deg)
    return r_nc @ np.array([[1.0 / f, 0.0, -cx / f], [0.0, 1.0 / f, -cy / f], [0.0, 0.0, 1.0]])


def _ground_hit(
    px: float, py: float, m: np.ndarray, drone_ned: tuple[float, float, float], ground_down_m: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """((2,) north, east in m; 2x2 Jacobian d(north, east)/d(x, y) in m/px) of the ground point of pixel
    (px, py), with `m` from `_ray_matrix` and the camera at drone_ned (m, NED); None as in `ground_point`."""
    height = ground_down_m - drone_ned[2]  # m, the camera's height above the plane
    ray = m @ np.array([px, py, 1.0])
    if not (height > 0.0 and ray[2] > _MIN_RAY_DOWN * np.linalg.norm(ray)):
        return None
    point = np.array(drone_ned[:2], np.float64) + height * ray[:2] / ray[2]
    # d(ray[:2] / ray[2]) / d(x, y), where d(ray) / d(x, y) = m[:, :2]
    jac = height * (m[:2, :2] * ray[2] - np.outer(ray[:2], m[2, :2])) / ray[2] ** 2
    return point, jac


def ground_point(
    px: float,
    py: float,
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    roll_deg: float,
    pitch_deg: float,
    yaw_deg: float,
    drone_ned: tuple[float, float, float],
    ground_down_m: float = 0.0,
) -> tuple[float, float] | None:
    """(north, east) metres where the ray through pixel (px, py) meets the plane down = ground_down_m.

    Args:
        px, py: image point, pixels.
        frame_size: (W, H) pixels.
        hfov_deg: the camera's horizontal field of view, degrees.
        camera_pitch_deg: the optical axis' pitch from the body's forward axis, degrees (-90: down).
        roll_deg, pitch_deg, yaw_deg: the vehicle's attitude, degrees (Z-Y-X, yaw from north clockwise).
        drone_ned: the vehicle's (camera's) (north, east, down) position, metres, local NED.
        ground_down_m: the ground plane's down coordinate, metres.

    Returns:
        (north, east) metres, local NED; None when the ray does not point down to the plane (at or above the
        horizon, or the camera not above the ground).
    """
    m = _ray_matrix(frame_size, hfov_deg, ned_from_camera(camera_pitch_deg, roll_deg, pitch_deg, yaw_deg))
    hit = _ground_hit(px, py, m, drone_ned, ground_down_m)
    return None if hit is None else (float(hit[0][0]), float(hit[0][1]))


def project_ground(
    north: float,
    east: float,
    frame_size: tuple[int, int],
    hfov_deg: float,
    camera_pitch_deg: float,
    roll_deg: float,
    pitch_deg: float,
    yaw_deg: float,
    drone_ned: tuple[float, float, float],
    ground_down_m: float = 0.0,
) -> tuple[float, float] | None:
    """The inverse of `ground_point`: the pixel (x, y) of the ground point (north, east, ground_down_m).

    Arguments as in `ground_point`; north, east in metres, local NED.

    Returns:
        (x, y) pixels (may lie outside the frame), or None when the point is behind the camera.
    """
    f, cx, cy = pinhole(frame_size, hfov_deg)
    r_nc = ned_from_camera(camera_pitch_deg, roll_deg, pitch_deg, yaw_deg)
    cam = r_nc.T @ (np.array([north, east, ground_down_m]) - np.asarray(drone_ned, np.float64))
    if not cam[2] > _MIN_DEPTH_M:
        return None
    return float(cx + f * cam[0] / cam[2]), float(cy + f * cam[1] / cam[2])


@dataclass(frozen=True)
class GroundEstimate:
    """The filtered target state at one measurement.

    Attributes:
        t: the measurement's time (the frame's receipt in the GCS), s.
        north_m, east_m: position, m, local NED.
        vn_mps, ve_mps: velocity, m/s, north and east.
        sigma_m: 1-sigma horizontal position uncertainty, m (sqrt of the mean of the two position variances).
        sigma_v_mps: 1-sigma velocity uncertainty, m/s (sqrt of the mean of the two velocity variances).
    """

    t: float
    north_m: float
    east_m: float
    vn_mps: float
    ve_mps: float
    sigma_m: float
    sigma_v_mps: float = math.inf

    def as_dict(self) -> dict[str, float]:
        """Rounded values for JSON: t (s), n, e (m), vn, ve (m/s), sigma_m (m)."""
        return {
            "t": round(self.t, 3),
            "n": round(self.north_m, 3),
            "e": round(self.east_m, 3),
            "vn": round(self.vn_mps, 3),
            "ve": round(self.ve_mps, 3),
            "sigma_m": round(self.sigma_m, 3),
        }


class GroundTracker:
    """Constant-velocity Kalman filter on (n, e, vn, ve) (m, m/s; local NED) of a target on the ground.

    Args:
        accel_sigma_mps2: 1-sigma of the target's acceleration per axis, m/s^2, in the discrete white-
            acceleration model: constant over each interval between measurements, independent between them.
        pixel_sigma: 1-sigma of the box centre's noise per image axis, pixels.
        max_gap_s: a gap between measurements longer than this (s) restarts the filter.
    """

    def __init__(
        self, accel_sigma_mps2: float = 1.0, pixel_sigma: float = 3.0, max_gap_s: float = 1.0
    ) -> None:
        if not (accel_sigma_mps2 >= 0.0 and pixel_sigma > 0.0 and max_gap_s > 0.0):
            raise ValueError(f"bad tracker noise/gap {accel_sigma_mps2}, {pixel_sigma}, {max_gap_s}")
        self.accel_sigma_mps2 = accel_sigma_mps2
        self.pixel_sigma = pixel_sigma
        self.max_gap_s = max_gap_s
        self.reset()

    def reset(self) -> None:
        """Forget the target: the next measurement starts the filter."""
        self._x = np.zeros(4)  # (n, e) m, (vn, ve) m/s, local NED
        self._p = np.zeros((4, 4))  # covariance of _x, SI units squared
        self._t: float | None = None  # s, time of the last measurement
        self._latest: GroundEstimate | None = None

    @property
    def latest(self) -> GroundEstimate | None:
        """The estimate at the last measurement (not predicted forward), or None before the first."""
        return self._latest

    def update(
        self,
        t: float,
        box: tuple[float, float, float, float] | None,
        frame_size: tuple[int, int],
        hfov_deg: float,
        camera_pitch_deg: float,
        roll_deg: float,
        pitch_deg: float,
        yaw_deg: float,
        drone_ned: tuple[float, float, float],
    ) -> GroundEstimate | None:
        """Fuse the ground point of the box's centre seen at time t.

        Args:
            t: the frame's time, s (its receipt in the GCS; must increase between measurements).
            box: the target's XYXY box, pixels, or None when it was not seen.
            frame_size, hfov_deg, camera_pitch_deg, roll_deg, pitch_deg, yaw_deg, drone_ned: camera and
                vehicle at t, as in `ground_point` (ground at down = 0).

        Returns:
            The new estimate; `latest` unchanged when there is no measurement (no box, a ray that misses the
            ground, or t not after the last measurement's).
        """
        if box is None or not all(math.isfinite(v) for v in (*box, *drone_ned, t)):
            return self._latest  # nothing to measure (a NaN would poison the state for good)
        if self._t is not None and not t > self._t:
            return self._latest
        m = _ray_matrix(frame_size, hfov_deg, ned_from_camera(camera_pitch_deg, roll_deg, pitch_deg, yaw_deg))
        hit = _ground_hit((box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0, m, drone_ned, 0.0)
        if hit is None:
            return self._latest
        z, jac = hit
        r = self.pixel_sigma**2 * (jac @ jac.T)  # 2x2 m^2, the measurement's covariance
        if self._t is None or t - self._t > self.max_gap_s:  # (re)start at rest, the speed unknown
            self._x = np.array([z[0], z[1], 0.0, 0.0])
            self._p = np.zeros((4, 4))
            self._p[:2, :2] = r
            self._p[2:, 2:] = np.eye(2) * _START_SPEED_SIGMA_MPS**2
        else:
            self._step(t - self._t, z, r)
        self._t = t
        x, p = self._x, self._p
        sigma = math.sqrt(max(0.5 * (p[0, 0] + p[1, 1]), 0.0))
        sigma_v = math.sqrt(max(0.5 * (p[2, 2] + p[3, 3]), 0.0))
        self._latest = GroundEstimate(t, float(x[0]), float(x[1]), float(x[2]), float(x[3]), sigma, sigma_v)
        return self._latest

    def _step(self, dt: float, z: np.ndarray, r: np.ndarray) -> None:
        """Predict dt seconds ahead, then fuse a (2,) north, east measurement (m) of covariance r (2x2, m^2).

        Constant velocity with discrete white-acceleration process noise; the Joseph-form update.
        """
        eye, zero = np.eye(2), np.zeros((2, 2))
        f = np.block([[eye, dt * eye], [zero, eye]])
        g = np.vstack([dt**2 / 2.0 * eye, dt * eye])  # 4x2: state change per unit acceleration
        x = f @ self._x
        p = f @ self._p @ f.T + self.accel_sigma_mps2**2 * (g @ g.T)
        h = np.hstack([eye, zero])
        k = np.linalg.solve(h @ p @ h.T + r, h @ p).T  # 4x2 gain P H^T S^-1 (S and P symmetric)
        self._x = x + k @ (z - h @ x)
        a = np.eye(4) - k @ h
        p = a @ p @ a.T + k @ r @ k.T
        self._p = 0.5 * (p + p.T)
