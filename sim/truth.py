"""Ground truth, the paper's Vicon: one record per rendered frame, to a JSONL file and live over UDP.

Live stream: each record is one UDP datagram holding one UTF-8 JSON object (no newline), sent to
127.0.0.1:14600 by default (`tar-sim --truth-udp HOST:PORT`, `--truth-udp off` to disable). Nothing needs to
connect first: a GCS binds that port and records the datagrams as mocap; lost datagrams are simply missing
frames. The JSONL file (`tar-sim --truth PATH`) holds the same objects, one per line, flushed per line.

Record fields (frames: local NED metres; pixels XYXY in the camera image, OpenCV convention):
    t: scenario time, s since the simulator started.
    stamp: wall-clock UNIX time of the frame, s.
    frame: frame index, from 0.
    drone: {n, e, d, yaw_deg, roll_deg, pitch_deg} of the vehicle.
    target: {n, e, d, yaw_deg} of the target's centre.
    target_box: [x0, y0, x1, y1] of the target's projected corners (through the sensor camera's lens)
        clipped to the image, or null when no part of it is in the image (given while an occluder covers
        it: see `visible`).
    visible: the target's visible_fraction >= the scenario camera's visible_min_fraction (default 0.5).
    visible_fraction: share of the target's projected area inside the image and not covered, [0, 1].
    distractors: one {id, n, e, box} per distractor of the scenario (id: its index in the scenario's
        `distractors`; n, e: its centre, m; box: [x0, y0, x1, y1] of its projected corners clipped to the
        image, like target_box, or null when no part of it is in the image; occluders are not considered).
    sensor: {exposure_ms, gain} the camera's auto-exposure chose for the frame, or null (clean camera,
        or no video).
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import IO, Any

import numpy as np

from sim.camera import DronePose, PinholeCamera, View, projected_box
from sim.lens import Lens
from sim.world import World

DEFAULT_TRUTH_UDP = ("127.0.0.1", 14600)


class TruthError(ValueError):
    """A truth destination is malformed or cannot be opened. The message is one clear line."""


def parse_hostport(text: str) -> tuple[str, int] | None:
    """Parse "HOST:PORT" (or "off"/"none" -> None).

    Raises:
        TruthError: not HOST:PORT with a port in 1..65535.
    """
    if text.strip().lower() in ("off", "none", ""):
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise TruthError(f"truth address {text!r} must be HOST:PORT (port 1..65535) or 'off'")
    return host.strip("[]"), int(port)


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def distractor_boxes(
    world: World, camera: PinholeCamera, drone: DronePose, t: float, lens: Lens | None = None
) -> list[dict[str, Any]]:
    """Every distractor's id, centre and projected box at time t (s) seen from a drone pose (see the module
    docstring's `distractors`); with a lens, where the distorted image shows it."""
    pose = camera.pose(drone)
    out = []
    for i, quad in enumerate(world.distractor_quads(t)):
        uv, z = camera.project(pose, quad.corners_ned)
        box = None
        if not np.any(z <= 0.01):
            box = projected_box(uv, camera.width, camera.height) if lens is None else lens.box(uv)
        n, e = quad.corners_ned[:, :2].mean(axis=0)
        out.append({"id": i, "n": _r(n), "e": _r(e), "box": None if box is None else [_r(v, 2) for v in box]})
    return out


def truth_record(
    t: float,
    stamp: float,
    frame: int,
    drone: DronePose,
    view: View,
    distractors: list[dict[str, Any]] | None = None,
    sensor: dict[str, float] | None = None,
) -> dict[str, Any]:
    """One truth record (see the module docstring for the fields and units)."""
    tn, te, td = view.target_ned
    return {
        "t": _r(t),
        "stamp": round(stamp, 4),
        "frame": frame,
        "drone": {
            "n": _r(drone.n),
            "e": _r(drone.e),
            "d": _r(drone.d),
            "yaw_deg": _r(drone.yaw_deg, 3),
            "roll_deg": _r(drone.roll_deg, 3),
            "pitch_deg": _r(drone.pitch_deg, 3),
        },
        "target": {"n": _r(tn), "e": _r(te), "d": _r(td), "yaw_deg": _r(view.target_yaw_deg, 3)},
        "target_box": None if view.target_box is None else [_r(v, 2) for v in view.target_box],
        "visible": bool(view.visible),
        "visible_fraction": _r(view.visible_fraction, 3),
        "distractors": distractors or [],
        "sensor": sensor,
    }


class TruthPublisher:
    """Writes truth records to a JSONL file and/or sends them as UDP datagrams.

    Args:
        path: JSONL file to write (created, truncated), or None.
        udp: (host, port) to send datagrams to, or None.

    Raises:
        TruthError: the file cannot be opened or the address cannot be resolved.
    """

    def __init__(
        self, path: str | Path | None = None, udp: tuple[str, int] | None = DEFAULT_TRUTH_UDP
    ) -> None:
        self._file: IO[str] | None = None
        self._sock: socket.socket | None = None
        self._addr: tuple[Any, ...] | None = None
        self.sent = 0
        if path is not None:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                self._file = open(path, "w", encoding="utf-8")  # noqa: SIM115 (closed in close())
            except OSError as exc:
                raise TruthError(f"cannot write truth file {path}: {exc.strerror or exc}") from None
        if udp is not None:
            try:
                family, kind, proto, _, addr = socket.getaddrinfo(udp[0], udp[1], type=socket.SOCK_DGRAM)[0]
            except OSError as exc:
                self.close()
                raise TruthError(f"cannot resolve truth address {udp[0]}:{udp[1]}: {exc}") from None
            self._sock = socket.socket(family, kind, proto)
            self._addr = addr

    def publish(self, record: dict[str, Any]) -> None:
        """Write one record (a line, flushed) and send it as one datagram (send errors are dropped)."""
        text = json.dumps(record, separators=(",", ":"))
        if self._file is not None:
            self._file.write(text + "\n")
            self._file.flush()
        if self._sock is not None and self._addr is not None:
            try:
                self._sock.sendto(text.encode(), self._addr)
                self.sent += 1
            except OSError:
                pass  # nobody listening (ICMP refused) or a full buffer: live truth is best effort

    def close(self) -> None:
        """Close the file and the socket (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> TruthPublisher:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
