"""The viser 3D scene: ground grid, drone with camera frustum, target, both trajectories.

The only file that imports viser. viser runs its own HTTP + WebSocket server on its own port (a thread);
the operator page embeds it in an iframe.

Frames: the scene's world is ENU (x east, y north, z up, metres) so viser's +Z-up default holds; inputs
are NED (north, east, down) and converted here. The camera frustum uses viser's OpenCV convention
(+Z forward, +X right, +Y down).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import viser
import viser.transforms as vtf

MAX_TRAIL_POINTS = 2000


def ned_to_enu(ned: Sequence[float]) -> np.ndarray:
    """(n, e, d) metres -> (x east, y north, z up) metres."""
    return np.array([ned[1], ned[0], -ned[2]], dtype=np.float64)


def body_wxyz(yaw_deg: float) -> np.ndarray:
    """Quaternion of the body (x forward, y left, z up) in ENU for a heading yaw_deg (0 north, cw+)."""
    return vtf.SO3.from_z_radians(math.pi / 2 - math.radians(yaw_deg)).wxyz


def camera_wxyz(tilt_deg: float) -> np.ndarray:
    """Quaternion of an OpenCV camera in the body frame; tilt_deg 0 = forward, -90 = straight down."""
    a = math.radians(-tilt_deg)
    z_c = np.array([math.cos(a), 0.0, -math.sin(a)])
    y_c = np.array([-math.sin(a), 0.0, -math.cos(a)])
    x_c = np.cross(y_c, z_c)
    return vtf.SO3.from_matrix(np.stack([x_c, y_c, z_c], axis=1)).wxyz


def _segments(points: np.ndarray) -> np.ndarray:
    """(K, 3) polyline -> (K-1, 2, 3) line segments (at least one degenerate segment)."""
    if len(points) < 2:
        p = points[0] if len(points) else np.zeros(3)
        return np.stack([p, p])[None].astype(np.float32)
    return np.stack([points[:-1], points[1:]], axis=1).astype(np.float32)


class Scene3D:
    """The live 3D view. Create once, call `update()` each tick (cheap), `stop()` at shutdown."""

    def __init__(
        self, *, host: str = "127.0.0.1", port: int = 8081, fov_deg: float = 70.0, aspect: float = 4 / 3
    ) -> None:
        self.server = viser.ViserServer(host=host, port=port, label="TAR GCS", verbose=False)
        self.port = self.server.get_port()
        self.host = host
        self.server.gui.configure_theme(
            control_width="small", dark_mode=True, show_logo=False, show_share_button=False
        )
        self.server.gui.main_panel.minimize()  # the embedded view is small: keep the scene uncovered
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=60.0, height=60.0, cell_size=1.0, section_size=5.0, plane="xy")
        self._drone = scene.add_frame("/drone", axes_length=0.6, axes_radius=0.04)
        self._camera = scene.add_camera_frustum(
            "/drone/camera", fov=math.radians(fov_deg), aspect=aspect, scale=0.6, color=(88, 166, 255)
        )
        self._target = scene.add_icosphere("/target", radius=0.3, color=(210, 153, 34), visible=False)
        self._drone_trail = scene.add_line_segments(
            "/trails/drone", _segments(np.zeros((1, 3))), colors=(88, 166, 255), thickness=0.05
        )
        self._target_trail = scene.add_line_segments(
            "/trails/target", _segments(np.zeros((1, 3))), colors=(210, 153, 34), thickness=0.05
        )
        self._trails: dict[str, list[np.ndarray]] = {"drone": [], "target": []}

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def update(
        self,
        drone_ned: Sequence[float],
        yaw_deg: float,
        target_ned: Sequence[float] | None = None,
        *,
        camera_tilt_deg: float = -90.0,
    ) -> None:
        """Move the drone (NED m, yaw deg) and the target (NED m or None = unknown); extend the trails."""
        p = ned_to_enu(drone_ned)
        self._append("drone", p)
        with self.server.atomic():
            self._drone.position = p
            self._drone.wxyz = body_wxyz(yaw_deg)
            self._camera.wxyz = camera_wxyz(camera_tilt_deg)
            self._drone_trail.points = _segments(np.asarray(self._trails["drone"]))
            if target_ned is not None:
                q = ned_to_enu(target_ned)
                self._append("target", q)
                self._target.position = q
                self._target.visible = True
                self._target_trail.points = _segments(np.asarray(self._trails["target"]))

    def replay(self, drone_ned: np.ndarray, target_ned: np.ndarray | None) -> None:
        """Show a recorded run: (N, 3) NED drone and (M, 3) NED target trajectories."""
        self._trails = {"drone": [ned_to_enu(p) for p in drone_ned[-MAX_TRAIL_POINTS:]], "target": []}
        if target_ned is not None and len(target_ned):
            self._trails["target"] = [ned_to_enu(p) for p in target_ned[-MAX_TRAIL_POINTS:]]
        with self.server.atomic():
            self._drone_trail.points = _segments(np.asarray(self._trails["drone"]))
            if self._trails["target"]:
                self._target_trail.points = _segments(np.asarray(self._trails["target"]))

    def _append(self, which: str, p: np.ndarray) -> None:
        trail = self._trails[which]
        if trail and np.linalg.norm(trail[-1] - p) < 0.05:
            return
        trail.append(p)
        if len(trail) > MAX_TRAIL_POINTS:
            del trail[: len(trail) - MAX_TRAIL_POINTS]

    def stop(self) -> None:
        self.server.stop()
