"""The viser 3D scene: ground grid, drone with camera frustum, target, both trajectories.

The only file that imports viser. viser runs its own HTTP + WebSocket server on its own port (a thread);
the operator page embeds it in an iframe.

Frames: the scene's world is ENU (x east, y north, z up, metres) so viser's +Z-up default holds; inputs
are NED (north, east, down) and converted here. The camera frustum uses viser's OpenCV convention
(+Z forward, +X right, +Y down).

Cost: viser's page renders on demand (a frame, then a short settle window of frames, for each change it
receives), so every message sent to it costs the operator's browser a burst of WebGL frames, on the CPU
where WebGL is software (SwiftShader, llvmpipe). `Scene3D.update()` may be called at any rate; it sends
to viser at most `max_hz` times a second, and only when the scene changed by more than can be seen.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import viser
import viser.transforms as vtf

MAX_TRAIL_POINTS = 2000
TRAIL_STEP_M = 0.05  # a trail point every 5 cm: finer is invisible at the view's scale
TRAILS = ("drone", "target", "estimate")  # the true target's trail and the GCS's estimate of it


def ned_to_enu(ned: Sequence[float]) -> np.ndarray:
    """(n, e, d) metres -> (x east, y north, z up) metres."""
    return np.array([ned[1], ned[0], -ned[2]], dtype=np.float64)


def body_wxyz(yaw_deg: float) -> np.ndarray:
    """Quaternion of the body (x forward, y left, z up) in ENU for a heading yaw_deg (0 north, cw+)."""
    return vtf.SO3.from_z_radians(math.pi / 2 - math.radians(yaw_deg)).wxyz


def camera_wxyz(camera_pitch_deg: float) -> np.ndarray:
    """Quaternion of an OpenCV camera in the body frame; camera_pitch_deg 0 = forward, -90 = straight down."""
    a = math.radians(-camera_pitch_deg)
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


@dataclass(frozen=True)
class Pose:
    """What the scene shows of the vehicle and the target: ENU metres, degrees; target None = unknown (the
    truth's target, from the simulator or mocap), estimate None = none (the GCS's own ground estimate)."""

    drone_enu: np.ndarray
    yaw_deg: float
    camera_pitch_deg: float
    target_enu: np.ndarray | None
    estimate_enu: np.ndarray | None = None

    def differs(self, other: Pose | None, move_m: float, turn_deg: float) -> bool:
        """True when `other` is None or any part moved more than move_m or turned more than turn_deg."""
        if other is None:
            return True
        moved = float(np.linalg.norm(self.drone_enu - other.drone_enu)) > move_m
        for a, b in ((self.target_enu, other.target_enu), (self.estimate_enu, other.estimate_enu)):
            if (a is None) != (b is None):
                return True
            if a is not None and b is not None:
                moved = moved or float(np.linalg.norm(a - b)) > move_m
        turned = abs((self.yaw_deg - other.yaw_deg + 180.0) % 360.0 - 180.0) > turn_deg
        return moved or turned or abs(self.camera_pitch_deg - other.camera_pitch_deg) > turn_deg


class Scene3D:
    """The live 3D view. Create once, call `update()` at any rate (cheap), `stop()` at shutdown.

    Args:
        host, port: viser's bind address (loopback: viser has no token) and port (0: a free one).
        fov_deg, aspect: the camera frustum's vertical field of view (degrees) and width / height.
        max_hz: at most this many sends to viser a second (each costs the browser a burst of frames).
        move_m, turn_deg: a change smaller than this (metres, degrees) is not sent: at the view's scale
            (a 60 m grid in a panel ~400 px wide, ~7 px a metre) it is below a pixel.
        clock: seconds, monotonic (tests pass their own).
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8081,
        fov_deg: float = 70.0,
        aspect: float = 4 / 3,
        max_hz: float = 1.0,
        move_m: float = 0.1,
        turn_deg: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not max_hz > 0.0:
            raise ValueError("max_hz must be > 0")
        self.period_s, self.move_m, self.turn_deg, self._clock = 1.0 / max_hz, move_m, turn_deg, clock
        self.server = viser.ViserServer(host=host, port=port, label="TAR GCS", verbose=False)
        self.port = self.server.get_port()
        self.host = host
        self.server.gui.configure_theme(
            control_width="small", dark_mode=True, show_logo=False, show_share_button=False
        )
        # Minimised to its title bar so the scene fills the panel; viser honours this only in its desktop
        # layout (>= 576 CSS px wide), which is why the page lays the iframe out at least that wide.
        self.server.gui.main_panel.minimize()
        self.server.initial_camera.position = (-14.0, -14.0, 12.0)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self._build(fov_deg, aspect)
        self._trails: dict[str, list[np.ndarray]] = {k: [] for k in TRAILS}
        self._sent: Pose | None = None
        self._sent_at = -math.inf
        self._appended = dict.fromkeys(TRAILS, 0)  # points ever appended (a full trail keeps its length)
        self._sent_appended = dict.fromkeys(TRAILS, 0)
        self.sends = 0  # batches of messages sent to viser (tests and benchmarks read it)

    def _build(self, fov_deg: float, aspect: float) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        # No shadow-map passes and no image-based lighting: this scene of lines and two small solids does
        # not need them, and where WebGL is software they are most of each frame's cost.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(None)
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
        # the GCS's estimate of where the target is on the ground (server.flight.ground_target)
        self._estimate = scene.add_icosphere("/estimate", radius=0.2, color=(63, 185, 80), visible=False)
        self._estimate_trail = scene.add_line_segments(
            "/trails/estimate", _segments(np.zeros((1, 3))), colors=(63, 185, 80), thickness=0.04
        )

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def update(
        self,
        drone_ned: Sequence[float],
        yaw_deg: float,
        target_ned: Sequence[float] | None = None,
        *,
        camera_pitch_deg: float = -90.0,
        estimate_ned: Sequence[float] | None = None,
    ) -> bool:
        """Move the drone (NED m, yaw deg), the true target and the GCS's estimate of it (NED m, None =
        unknown); extend the trails.

        The trails take every call; viser gets the scene only when `max_hz` allows and it changed.

        Returns:
            True when this call sent the scene to viser.
        """
        pose = Pose(
            ned_to_enu(drone_ned),
            float(yaw_deg),
            float(camera_pitch_deg),
            None if target_ned is None else ned_to_enu(target_ned),
            None if estimate_ned is None else ned_to_enu(estimate_ned),
        )
        self._append("drone", pose.drone_enu)
        if pose.target_enu is not None:
            self._append("target", pose.target_enu)
        if pose.estimate_enu is not None:
            self._append("estimate", pose.estimate_enu)
        now = self._clock()
        if now - self._sent_at < self.period_s or not pose.differs(self._sent, self.move_m, self.turn_deg):
            return False
        self._send(pose)
        self._sent, self._sent_at = pose, now
        return True

    def _send(self, pose: Pose) -> None:
        with self.server.atomic():
            self._drone.position = pose.drone_enu
            self._drone.wxyz = body_wxyz(pose.yaw_deg)
            self._camera.wxyz = camera_wxyz(pose.camera_pitch_deg)
            if pose.target_enu is not None:
                self._target.position = pose.target_enu
                self._target.visible = True
            if pose.estimate_enu is not None:
                self._estimate.position = pose.estimate_enu
            self._estimate.visible = pose.estimate_enu is not None
            self._send_trails()
        self.sends += 1

    def _send_trails(self) -> None:
        """Send a trail only when it changed since viser last saw it; an emptied trail is hidden."""
        handles = {"drone": self._drone_trail, "target": self._target_trail, "estimate": self._estimate_trail}
        for which, handle in handles.items():
            if self._appended[which] == self._sent_appended[which]:
                continue
            trail = self._trails[which]
            handle.visible = bool(trail)
            if trail:
                handle.points = _segments(np.asarray(trail))
            self._sent_appended[which] = self._appended[which]

    def replay(self, drone_ned: np.ndarray, target_ned: np.ndarray | None) -> None:
        """Show a recorded run: (N, 3) NED drone and (M, 3) NED target trajectories."""
        self._trails = {k: [] for k in TRAILS}
        self._trails["drone"] = [ned_to_enu(p) for p in drone_ned[-MAX_TRAIL_POINTS:]]
        if target_ned is not None and len(target_ned):
            self._trails["target"] = [ned_to_enu(p) for p in target_ned[-MAX_TRAIL_POINTS:]]
        self._appended = {k: v + 1 for k, v in self._appended.items()}  # new trails: send both
        with self.server.atomic():
            self._send_trails()
        self.sends += 1

    def _append(self, which: str, p: np.ndarray) -> None:
        trail = self._trails[which]
        if trail and np.linalg.norm(trail[-1] - p) < TRAIL_STEP_M:
            return
        trail.append(p)
        self._appended[which] += 1
        if len(trail) > MAX_TRAIL_POINTS:
            del trail[: len(trail) - MAX_TRAIL_POINTS]

    def stop(self) -> None:
        self.server.stop()
