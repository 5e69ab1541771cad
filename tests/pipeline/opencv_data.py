"""Real photos that Debian's `opencv-doc` package ships (examples/data), for tests through the real parts.

`opencv_data_dir()` finds the package's data directory and installs the package with apt-get when it is
missing (CI must not skip these tests); when it cannot, it fails the test with the command that fixes it.

Truth for box.png in box_in_scene.png: a homography from six hand-picked correspondences (box corner,
photo-window corners, the ends of the "PAN DUCALE" label), read at 6-8x zoom on gridded crops of both
pictures; the fit's residuals are <= 3.3 px and the warped template's edges were checked by eye to lie on
the scene's (the box's left edge, its letters and the photo window). Its right part is covered by another
box, so the truth is the whole front face projected (amodal), as a homography answers.

Videos: the package's html/ folder has box.mp4.gz (a textured box moved by a hand) and cup.mp4.gz (a dark
bottle turned by a hand before a plain wall). Truth boxes there come from colour segmentation (box: HSV
hue 12-35, saturation >= 110, value >= 90, the largest component after a 9 px close and a 5 px open;
bottle: value <= 40, components >= 500 px after a 5 px open), each frame's mask and box checked by eye.
"""

from __future__ import annotations

import gzip
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from server.pipeline.types import Box

PACKAGE = "opencv-doc"
DATA_DIRS = (Path("/usr/share/doc/opencv-doc/examples/data"), Path("/usr/share/opencv4/samples/data"))
# Scenes from the same package without the cookie box in them (graffiti, aerial, building, fruit, desk...).
NEGATIVE_SCENES = ("graf3.png", "aero3.jpg", "building.jpg", "fruits.jpg", "basketball1.png", "home.jpg")

# (template px, scene px) pairs for box.png -> box_in_scene.png, hand-picked (module docstring).
BOX_CORRESPONDENCES = (
    ((2.0, 2.0), (119.5, 161.0)),  # the box's top-left corner
    ((141.0, 20.0), (186.25, 177.0)),  # photo window, top-left
    ((141.0, 204.0), (166.25, 271.25)),  # photo window, bottom-left
    ((280.0, 203.5), (243.75, 282.2)),  # photo window, bottom-right
    ((140.0, 57.0), (178.75, 196.25)),  # "PAN DUCALE" label, top end
    ((140.0, 165.0), (165.0, 250.0)),  # "PAN DUCALE" label, bottom end
)


# Object boxes (XYXY px) in frames of box.mp4 and cup.mp4 by that segmentation; frame -> box.
BOX_MP4 = {0: (298, 13, 595, 240), 300: (134, 113, 488, 364), 400: (302, 76, 578, 236)}
CUP_MP4 = {0: (313, 125, 414, 383), 72: (23, 178, 300, 414), 162: (285, 144, 367, 347)}


def _find() -> Path | None:
    for d in DATA_DIRS:
        if (d / "box.png").is_file():
            return d
    return None


def opencv_data_dir() -> Path:
    """The directory with box.png, box_in_scene.png, graf1.png, graf3.png, H1to3p.xml and more.

    Installs `opencv-doc` with apt-get (through sudo when not root) if it is missing; fails the calling
    test with the fixing command when that is impossible.
    """
    found = _find()
    if found is not None:
        return found
    cmd = ["apt-get", "install", "-y", "-qq", "--no-install-recommends", PACKAGE]
    if os.geteuid() != 0:
        cmd = ["sudo", "-n", *cmd] if shutil.which("sudo") else cmd
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, check=False)
    if done.returncode != 0:
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True, timeout=600, env=env, check=False)
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, check=False)
    found = _find()
    if found is None:
        last = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        pytest.fail(f"needs Debian's {PACKAGE} (run: sudo apt-get install -y {PACKAGE}): {last[0]}", False)
    return found


def read_rgb(path: Path) -> np.ndarray:
    """A picture as HxWx3 uint8 RGB (the package's grey PNGs become three equal channels)."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        pytest.fail(f"cannot read {path}", False)
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def box_truth(template_wh: tuple[int, int]) -> Box:
    """The cookie box's true XYXY box in box_in_scene.png, from BOX_CORRESPONDENCES."""
    src = np.float32([p for p, _ in BOX_CORRESPONDENCES])
    dst = np.float32([q for _, q in BOX_CORRESPONDENCES])
    hom, _ = cv2.findHomography(src, dst, 0)
    w, h = template_wh
    quad = cv2.perspectiveTransform(np.float32([[0, 0], [w, 0], [w, h], [0, h]])[None], hom)[0]
    return Box(*(float(v) for v in quad.min(axis=0)), *(float(v) for v in quad.max(axis=0)))


def graf_homography(data: Path) -> np.ndarray:
    """(3, 3) the true homography graf1.png -> graf3.png that the package ships (H1to3p.xml)."""
    fs = cv2.FileStorage(str(data / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
    hom = fs.getNode("H13").mat()
    fs.release()
    return np.asarray(hom, np.float64)


def video_frames(data: Path, name: str, indices: set[int]) -> dict[int, np.ndarray]:
    """Frames (HxWx3 uint8 RGB) of a video the package ships: "box.mp4" / "cup.mp4" (html/, gzipped) or an
    examples/data video such as "Megamind.avi"."""
    gz = data.parents[1] / "opencv4" / "html" / f"{name}.gz"
    with tempfile.TemporaryDirectory() as tmp:
        path = data / name
        if gz.is_file():
            path = Path(tmp) / name
            path.write_bytes(gzip.decompress(gz.read_bytes()))
        cap = cv2.VideoCapture(str(path))
        out: dict[int, np.ndarray] = {}
        i = 0
        while len(out) < len(indices):
            ok, bgr = cap.read()
            if not ok:
                break
            if i in indices:
                out[i] = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            i += 1
        cap.release()
    if len(out) < len(indices):
        pytest.fail(f"{name}: frames {sorted(indices - set(out))} missing", False)
    return out
