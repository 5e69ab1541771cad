"""A picture of a scenario's target that is not a frame crop (the eval's template query): its texture,
rotated and rescaled, on mid grey. The simulator owns it (its own textures); the GCS gets it as a file
(`tar-sim --template PATH`), never by importing the simulator.

Pixels: the square picture (side >= `side_px`), RGB, grey in all channels when the scenario's camera is.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sim.scenario import Scenario
from sim.world import apriltag_image, photo_image

BACKGROUND = 128  # mid grey behind the texture and in the rotation's corners


def template_image(scenario: Scenario, angle_deg: float = 20.0, side_px: int = 160) -> np.ndarray:
    """The target's texture rotated by `angle_deg` (counter-clockwise) with its longer side `side_px`.

    Returns:
        (S, S, 3) uint8 RGB, S = ceil(hypot) of the rescaled texture's sides.
    """
    spec = scenario.target
    if spec.kind == "apriltag":
        img = cv2.cvtColor(apriltag_image(spec.tag_id), cv2.COLOR_GRAY2RGB)
        alpha = np.full(img.shape[:2], 255, np.uint8)
    else:
        img, alpha = photo_image(spec.photo, spec.hue_shift_deg)
    back = np.full_like(img, BACKGROUND)
    a = alpha[..., None] / 255.0
    img = (img * a + back * (1 - a)).astype(np.uint8)
    scale = side_px / max(img.shape[:2])
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), angle_deg, 1.0)
    size = int(np.ceil(np.hypot(w, h)))
    m[:, 2] += ((size - w) / 2, (size - h) / 2)
    grey = (BACKGROUND,) * 3
    img = cv2.warpAffine(img, m, (size, size), flags=cv2.INTER_LINEAR, borderValue=grey)
    if scenario.camera.grayscale:
        img = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
    return np.ascontiguousarray(img)


def write_template(scenario: Scenario, path: Path) -> None:
    """template_image(scenario) as a PNG file at `path`. Raises OSError when it cannot be written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", cv2.cvtColor(template_image(scenario), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"cannot encode the template picture for {path}")
    path.write_bytes(png.tobytes())
