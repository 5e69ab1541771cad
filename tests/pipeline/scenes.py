"""Test scenes made from real photographs (scikit-image's bundled data), composed into 640x480 frames.

Objects are crops of real photos (a cat, a coffee cup, an astronaut, a rocket, a helmet, a space shuttle)
pasted over a real texture (grass, gravel or brick, tinted to RGB). `sequence` moves and scales a target,
keeps distractors in view and lets an occluder cover the target for a while. Everything is deterministic
for a given seed. Pixels: x right, y down; boxes XYXY pixels (server.pipeline.types.Box).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import skimage.data

from server.pipeline.types import Box

WIDTH, HEIGHT = 640, 480

# name -> (skimage.data function, crop rows y0:y1, cols x0:x1 in the original photo, transform)
_PATCHES: dict[str, tuple[str, tuple[int, int, int, int], str]] = {
    "cat": ("chelsea", (0, 300, 20, 380), ""),
    "cup": ("coffee", (0, 390, 70, 490), ""),
    "astronaut": ("astronaut", (0, 300, 110, 360), ""),
    "helmet": ("astronaut", (345, 512, 290, 512), ""),
    "shuttle": ("astronaut", (0, 290, 350, 475), ""),
    "rocket": ("rocket", (100, 427, 230, 410), ""),
    # Look-alikes: the same photos seen differently (mirrored, grey, another crop).
    "cat_grey": ("chelsea", (20, 300, 60, 420), "grey,flip"),
    "cup_flip": ("coffee", (0, 400, 40, 520), "flip"),
}

Motion = Callable[[float], tuple[float, float, float]]
"""Target motion: u in [0, 1] (progress through the sequence) -> (centre x px, centre y px, scale)."""


@cache
def _photo(name: str) -> np.ndarray:
    return np.ascontiguousarray(getattr(skimage.data, name)())


def patch(name: str, height_px: int) -> np.ndarray:
    """A real-photo object crop, resized to height_px (aspect kept).

    Args:
        name: one of `patch_names()`.
        height_px: output height in pixels.

    Returns:
        hxwx3 uint8 RGB.
    """
    src, (y0, y1, x0, x1), transform = _PATCHES[name]
    img = _photo(src)[y0:y1, x0:x1]
    if "grey" in transform:
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        img = np.repeat(grey[:, :, None], 3, axis=2)
    if "flip" in transform:
        img = img[:, ::-1]
    w = max(2, round(img.shape[1] * height_px / img.shape[0]))
    return np.ascontiguousarray(cv2.resize(img, (w, height_px), interpolation=cv2.INTER_AREA))


def patch_names() -> list[str]:
    """Names `patch` accepts."""
    return list(_PATCHES)


def background(texture: str = "grass", width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """A real texture photo (grass, gravel or brick), tinted to RGB and resized.

    Returns:
        height x width x 3 uint8 RGB.
    """
    tints = {"grass": (0.55, 0.8, 0.4), "gravel": (0.8, 0.75, 0.7), "brick": (0.9, 0.6, 0.5)}
    grey = cv2.resize(_photo(texture), (width, height), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    rgb = grey[:, :, None] * np.asarray(tints[texture], np.float32)[None, None, :] + 20.0
    return np.clip(rgb, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Placement:
    """One object pasted into a frame.

    Attributes:
        image: hxwx3 uint8 RGB patch.
        x: left edge, px (may be negative or beyond the frame: the patch is clipped).
        y: top edge, px.
    """

    image: np.ndarray
    x: float
    y: float

    @property
    def box(self) -> Box:
        h, w = self.image.shape[:2]
        return Box(float(self.x), float(self.y), float(self.x + w), float(self.y + h))


def compose(bg: np.ndarray, placements: Iterable[Placement]) -> tuple[np.ndarray, list[Box | None]]:
    """Paste placements over a copy of a background, in order (later ones on top).

    Args:
        bg: HxWx3 uint8 RGB.
        placements: objects to paste.

    Returns:
        (HxWx3 uint8 RGB image, one box per placement: the pasted rectangle clipped to the frame, or None
        when it lies wholly outside). Boxes ignore occlusion by later placements.
    """
    out = bg.copy()
    H, W = out.shape[:2]
    boxes: list[Box | None] = []
    for p in placements:
        h, w = p.image.shape[:2]
        x0, y0 = round(p.x), round(p.y)
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(W, x0 + w), min(H, y0 + h)
        if cx1 - cx0 < 1 or cy1 - cy0 < 1:
            boxes.append(None)
            continue
        out[cy0:cy1, cx0:cx1] = p.image[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        boxes.append(Box(float(cx0), float(cy0), float(cx1), float(cy1)))
    return out, boxes


def ellipse_motion(cx: float = 330.0, cy: float = 250.0, rx: float = 130.0, ry: float = 60.0) -> Motion:
    """The target goes once round an ellipse while its scale swings between 0.8 and 1.2."""

    def motion(u: float) -> tuple[float, float, float]:
        a = 2.0 * math.pi * u
        return cx + rx * math.cos(a), cy + ry * math.sin(a), 1.0 + 0.2 * math.sin(2.0 * a)

    return motion


def linear_motion(start: tuple[float, float], end: tuple[float, float], scale: tuple[float, float]) -> Motion:
    """Straight line from start to end (centre px) while the scale goes linearly from scale[0] to scale[1]."""

    def motion(u: float) -> tuple[float, float, float]:
        return (
            start[0] + (end[0] - start[0]) * u,
            start[1] + (end[1] - start[1]) * u,
            scale[0] + (scale[1] - scale[0]) * u,
        )

    return motion


# Distractor slots: corners and the right edge, clear of ellipse_motion's default path.
_SLOTS = [(70.0, 70.0), (570.0, 70.0), (70.0, 415.0), (570.0, 415.0), (600.0, 245.0)]


def sequence(
    n: int,
    target: str = "cat",
    distractors: Sequence[str] = ("cup", "astronaut", "rocket"),
    motion: Motion | None = None,
    occlusion: tuple[int, int] | None = None,
    *,
    target_height_px: int = 100,
    distractor_height_px: int = 90,
    texture: str = "grass",
    seed: int = 0,
    with_distractors: bool = False,
) -> Iterator[tuple]:
    """A moving, scaling target among distractors, optionally hidden by an occluder for a while.

    Args:
        n: number of frames (30 fps in mind: an occlusion of 30-60 frames is 1-2 s).
        target: patch name of the target.
        distractors: patch names kept in view (in fixed slots, jittering a few px).
        motion: target path (default `ellipse_motion()`).
        occlusion: (start, end) frame indices; on frames start <= i < end an opaque panel (another
            texture) covers the target's whole path during that interval.
        target_height_px: target height at scale 1.
        distractor_height_px: distractor height.
        texture: background texture.
        seed: jitter seed (same seed, same frames).
        with_distractors: also yield the distractors' boxes.

    Yields:
        (HxWx3 uint8 RGB 640x480 image, target Box or None while occluded) per frame, or
        (image, target box, list of distractor Boxes) when with_distractors.
    """
    motion = motion or ellipse_motion()
    rng = np.random.default_rng(seed)
    bg = background(texture)
    base = patch(target, target_height_px)
    others = [patch(name, distractor_height_px) for name in distractors]
    jitter = rng.normal(0.0, 2.0, size=(n, len(others), 2))
    panel = _occluder(base, motion, n, occlusion, texture)
    for i in range(n):
        u = i / max(1, n - 1)
        cx, cy, s = motion(u)
        img = _scaled(base, s)
        h, w = img.shape[:2]
        placements = [Placement(img, cx - w / 2.0, cy - h / 2.0)]
        for k, other in enumerate(others):
            sx, sy = _SLOTS[k % len(_SLOTS)]
            oh, ow = other.shape[:2]
            placements.append(Placement(other, sx - ow / 2 + jitter[i, k, 0], sy - oh / 2 + jitter[i, k, 1]))
        hidden = occlusion is not None and occlusion[0] <= i < occlusion[1]
        if hidden and panel is not None:
            placements.append(panel)
        image, boxes = compose(bg, placements)
        truth = None if hidden else boxes[0]
        yield (image, truth, boxes[1 : 1 + len(others)]) if with_distractors else (image, truth)


def _scaled(img: np.ndarray, s: float) -> np.ndarray:
    h, w = img.shape[:2]
    return cv2.resize(img, (max(2, round(w * s)), max(2, round(h * s))), interpolation=cv2.INTER_AREA)


def _occluder(
    base: np.ndarray, motion: Motion, n: int, occlusion: tuple[int, int] | None, texture: str
) -> Placement | None:
    """An opaque panel covering the union of the target's boxes during the occlusion, plus a margin."""
    if occlusion is None or occlusion[1] <= occlusion[0]:
        return None
    h, w = base.shape[:2]
    x0 = y0 = math.inf
    x1 = y1 = -math.inf
    for i in range(occlusion[0], min(n, occlusion[1])):
        cx, cy, s = motion(i / max(1, n - 1))
        x0, y0 = min(x0, cx - w * s / 2), min(y0, cy - h * s / 2)
        x1, y1 = max(x1, cx + w * s / 2), max(y1, cy + h * s / 2)
    margin = 12.0
    x0, y0, x1, y1 = x0 - margin, y0 - margin, x1 + margin, y1 + margin
    other = "brick" if texture != "brick" else "gravel"
    panel = background(other, max(2, round(x1 - x0)), max(2, round(y1 - y0)))
    return Placement(panel, x0, y0)


def write_clip(path: str | Path, frames: Iterable[np.ndarray], fps: int = 30) -> Path:
    """Write HxWx3 uint8 RGB frames to an H.264 mp4 (PyAV).

    Args:
        path: output file (.mp4).
        frames: images of one size (even width and height).
        fps: frame rate.

    Returns:
        The path written.
    """
    import av

    path = Path(path)
    with av.open(str(path), mode="w") as container:
        stream = None
        for image in frames:
            if stream is None:
                stream = container.add_stream("libx264", rate=fps)
                stream.width, stream.height = int(image.shape[1]), int(image.shape[0])
                stream.pix_fmt = "yuv420p"
                stream.options = {"preset": "ultrafast", "crf": "18"}
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    return path
