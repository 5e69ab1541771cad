"""A click's object: SAM's mask under the point, corrected for the two ways it misses a small target.

SAM's single-mask point prompt picks one level of the part/object/ground hierarchy. On the simulator's
45 px ground robot it picked the ground (a 457x327 px mask of grass) or a part (the 18-25 px cup on top,
a third of the robot), and a tracker started on either loses the robot within seconds. So:
- a mask over CLICK_MAX_FRAC of the frame is the ground: the click is prompted again with a box of
  CLICK_BOX_FRAC of the frame's short side around it;
- a mask whose longer side is under CLICK_SMALL_FRAC of the frame's short side may be a part: the click
  is prompted again with a square box CLICK_GROW times that side around it, and SAM's mask of what fills
  that box is taken when it is larger (on rendered frames: the robot's 34-40 px body in 16 of 16 frames
  where the point gave its cup).
Pixels: x right, y down, frame pixels; boxes XYXY.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.pipeline.segment import LABEL_FG
from server.pipeline.types import Box, Mask

CLICK_MAX_FRAC = 0.2  # a click's mask over this fraction of the frame is the ground, not the object
CLICK_BOX_FRAC = 0.2  # ...then it is prompted again with a box this fraction of the frame's short side
CLICK_SMALL_FRAC = 0.08  # a mask's longer side under this fraction of the short side may be a part
CLICK_GROW = 2.5  # ...then it is prompted again with a box this many times that side


def click_mask(segmenter: Any, emb: Any, x: float, y: float, width: int, height: int) -> Mask:
    """The mask of the object under a click.

    Args:
        segmenter: a Segmenter (point, predict).
        emb: the frame's embedding from `segmenter.embed`.
        x, y: the click, frame pixels.
        width, height: the frame's size, px.

    Returns:
        Mask: (height, width) bool; empty when SAM found nothing under the click.
    """
    mask = segmenter.point(emb, x, y)
    box = mask.box()
    if box is None:
        return mask
    short = min(width, height)
    if box.area > CLICK_MAX_FRAC * width * height:
        prompt = _square(x, y, CLICK_BOX_FRAC * short, width, height)
        inside = _prompted(segmenter, emb, x, y, prompt, width, height)
        return inside if inside is not None else Mask(prompt.mask(width, height), 0.0)
    side = max(box.width, box.height)
    if side < CLICK_SMALL_FRAC * short:
        prompt = _square(x, y, CLICK_GROW * side, width, height)
        whole = _prompted(segmenter, emb, x, y, prompt, width, height)
        if whole is not None and whole.area > mask.area:
            return whole
    return mask


def _square(x: float, y: float, side: float, width: int, height: int) -> Box:
    """A side x side px box centred on (x, y), clipped to the frame."""
    half = side / 2.0
    return Box(x - half, y - half, x + half, y + half).clipped(width, height)


def _prompted(
    segmenter: Any, emb: Any, x: float, y: float, prompt: Box, width: int, height: int
) -> Mask | None:
    """SAM's mask for the click plus a box prompt, kept within the box grown by 10 %; None when empty."""
    alt = segmenter.predict(emb, np.array([[x, y]], np.float32), np.array([LABEL_FG]), box=prompt)
    m = alt.mask & prompt.grown(0.1).mask(width, height)
    return Mask(m, float(alt.score)) if m.any() else None
