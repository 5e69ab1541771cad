"""A test pattern whose top strip carries the frame counter as a bar code (`pattern_frame`, `read_counter`),
robust to H.264 artefacts: the latency and freshness checks of the video path read it back.

Pixels: HxWx3 uint8 RGB; the strip is the top COUNTER_STRIP_PX rows.
"""

from __future__ import annotations

import functools
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sim.rtsp import RtspServer

COUNTER_BITS = 16
COUNTER_STRIP_PX = 24


def draw_counter(image: np.ndarray, value: int) -> None:
    """Write value mod 2**16 as a bar code into the top strip of image, in place.

    The strip holds 32 cells across the width: the 16 bits of the value, then their complement (a check
    that rejects frames torn by packet loss). Cells are black or white, COUNTER_STRIP_PX tall.

    Args:
        image: HxWx3 uint8 RGB, W >= 128.
        value: the counter (taken mod 2**16).
    """
    value &= (1 << COUNTER_BITS) - 1
    bits = [(value >> i) & 1 for i in range(COUNTER_BITS)]
    bits += [1 - b for b in bits]
    cell = image.shape[1] // len(bits)
    for i, bit in enumerate(bits):
        image[:COUNTER_STRIP_PX, i * cell : (i + 1) * cell] = 255 if bit else 0


def read_counter(image: np.ndarray) -> int | None:
    """The value `draw_counter` wrote into image, or None when the strip does not check.

    Args:
        image: HxWx3 uint8 RGB (a decoded frame, possibly with compression artefacts).
    """
    n = 2 * COUNTER_BITS
    cell = image.shape[1] // n
    strip = image[4 : COUNTER_STRIP_PX - 4, : n * cell].mean(axis=(0, 2))
    inner = strip.reshape(n, cell)[:, cell // 4 : cell - cell // 4].mean(axis=1)
    bits = (inner > 127).astype(int)
    low, check = bits[:COUNTER_BITS], bits[COUNTER_BITS:]
    if np.any(low == check):
        return None
    return int(sum(int(b) << i for i, b in enumerate(low)))


@functools.lru_cache(maxsize=4)
def _gradient(width: int, height: int) -> np.ndarray:
    """height x width x 3 uint8: red grows to the right, green downwards."""
    ys, xs = np.mgrid[0:height, 0:width]
    img = np.zeros((height, width, 3), np.uint8)
    img[..., 0] = (xs * 255 // max(width - 1, 1)).astype(np.uint8)
    img[..., 1] = (ys * 255 // max(height - 1, 1)).astype(np.uint8)
    return img


def pattern_frame(index: int, width: int = 640, height: int = 480) -> np.ndarray:
    """A moving test pattern: colour gradient, a sliding square, and the frame counter bar code on top.

    Args:
        index: frame number (drives the motion and the bar code).
        width: image width, px.
        height: image height, px.

    Returns:
        height x width x 3 uint8 RGB.
    """
    img = _gradient(width, height).copy()
    img[..., 2] = np.uint8((index * 4) % 256)
    side = max(height // 6, 8)
    x0 = (index * 6) % max(width - side, 1)
    y0 = height // 2 - side // 2
    img[y0 : y0 + side, x0 : x0 + side] = (255, 255, 255)
    draw_counter(img, index)
    return img


def serve_pattern(server: RtspServer, *, duration_s: float | None = None) -> int:
    """Push `pattern_frame`s into a started server at its fps; returns the number of frames pushed."""
    period = 1.0 / server.fps
    start = time.monotonic()
    index = 0
    while duration_s is None or time.monotonic() - start < duration_s:
        server.push(pattern_frame(index, server.width, server.height))
        index += 1
        time.sleep(max(0.0, start + index * period - time.monotonic()))
    return index
