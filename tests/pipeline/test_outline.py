"""server.pipeline.outline: the least-area rectangle of a mask, in the picture corners' turning order."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from server.pipeline.geometry import _signed_area  # the matcher's own orientation test
from server.pipeline.outline import outline_corners


@pytest.mark.parametrize("angle", [0.0, 20.0, 45.0, -30.0])
def test_a_turned_square_is_outlined_by_its_own_corners(angle: float) -> None:
    mask = np.zeros((300, 300), np.uint8)
    square = cv2.boxPoints(((150.0, 150.0), (100.0, 100.0), angle))
    cv2.fillConvexPoly(mask, np.round(square).astype(np.int32), 1)
    ys, xs = np.nonzero(mask)
    quad = outline_corners(xs, ys)
    assert quad.shape == (4, 2)
    assert abs(_signed_area(quad)) == pytest.approx(100.0 * 100.0, rel=0.05)  # the square, not its box
    default = np.float32([[0, 0], [1, 0], [1, 1], [0, 1]])  # a picture's TL, TR, BR, BL
    assert np.sign(_signed_area(quad)) == np.sign(_signed_area(default))
    box = (xs.max() + 1 - xs.min()) * (ys.max() + 1 - ys.min())
    if angle % 90:
        assert box > 1.3 * abs(_signed_area(quad))  # what the axis-aligned box would have been
