"""click_mask: a click's object, on a fake segmenter (the rules) and on the real SAM (the sim's robot)."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.click import CLICK_BOX_FRAC, click_mask
from server.pipeline.types import Box, Mask

W, H = 320, 240


class PartsSegmenter:
    """A point gives the innermost rectangle under it; a box prompt gives the largest rectangle inside
    the box that holds the point (SAM's part/whole levels); a point on no rectangle gives the frame."""

    def __init__(self, rects: list[Box]) -> None:
        self.rects = rects
        self.prompts: list[Box | None] = []

    def _under(self, x: float, y: float) -> list[Box]:
        return [r for r in self.rects if r.x0 <= x < r.x1 and r.y0 <= y < r.y1]

    def point(self, emb: object, x: float, y: float) -> Mask:
        under = self._under(x, y)
        if not under:
            return Mask(np.ones((H, W), bool), 0.9)
        return Mask(min(under, key=lambda r: r.area).mask(W, H), 0.9)

    def predict(self, emb: object, points: np.ndarray, labels: np.ndarray, box: Box | None = None) -> Mask:
        self.prompts.append(box)
        x, y = points[0]
        inside = [
            r
            for r in self._under(x, y)
            if box and box.x0 <= r.x0 and box.y0 <= r.y0 and r.x1 <= box.x1 and r.y1 <= box.y1
        ]
        if not inside:
            return Mask(np.ones((H, W), bool), 0.8)
        return Mask(max(inside, key=lambda r: r.area).mask(W, H), 0.85)


def test_a_small_part_is_grown_to_the_whole_object() -> None:
    body, cup = Box(100, 100, 130, 130), Box(107, 107, 121, 121)  # the cup: 14 px, under 0.08 * 240
    seg = PartsSegmenter([body, cup])
    m = click_mask(seg, None, 114, 114, W, H)
    assert m.box() == body
    assert m.score == pytest.approx(0.85)
    assert seg.prompts
    assert seg.prompts[0] is not None


def test_a_small_object_alone_is_kept_when_the_grown_prompt_finds_nothing_larger() -> None:
    cup = Box(110, 110, 118, 118)
    seg = PartsSegmenter([cup])
    assert click_mask(seg, None, 114, 114, W, H).box() == cup


def test_a_large_enough_mask_is_taken_as_it_is() -> None:
    body, inner = Box(60, 60, 160, 160), Box(80, 80, 120, 120)  # inner: 40 px, over 0.08 * 240
    seg = PartsSegmenter([body, inner])
    assert click_mask(seg, None, 100, 100, W, H).box() == inner
    assert seg.prompts == []


def test_a_click_on_the_ground_stays_within_a_box_around_it() -> None:
    seg = PartsSegmenter([Box(10, 10, 20, 20)])
    m = click_mask(seg, None, 200, 150, W, H)
    box = m.box()
    side = CLICK_BOX_FRAC * min(W, H)
    assert box is not None
    assert box.x1 - box.x0 <= 1.2 * side + 2
    assert box.y1 - box.y0 <= 1.2 * side + 2  # the prompt grown by 10 %
    assert box.x0 <= 200 <= box.x1
    assert box.y0 <= 150 <= box.y1


@pytest.mark.slow
@pytest.mark.models
def test_a_click_on_the_simulated_robot_gives_its_body_not_its_cup(segmenter) -> None:
    """SAM's point prompt on the rendered ground robot's centre gives its 20-25 px cup on these frames
    (a third of the robot); click_mask must give the body (34-40 px; the truth box is the robot's photo
    square, 54-57 px)."""
    from tests.pipeline.sim_scenes import sim_sequence

    seq = list(sim_sequence("turtle_sine", 181, seed=3))
    grown = 0
    for i in (90, 120, 180):
        image, truth = seq[i]
        assert truth is not None
        emb = segmenter.embed(image)
        x, y = truth.center
        part = segmenter.point(emb, x, y).box()
        got = click_mask(segmenter, emb, x, y, image.shape[1], image.shape[0]).box()
        assert got is not None
        assert part is not None
        side = max(got.x1 - got.x0, got.y1 - got.y0)
        truth_side = max(truth.x1 - truth.x0, truth.y1 - truth.y0)
        assert side >= 0.55 * truth_side, (i, got, part, truth)
        assert side <= truth_side + 4, (i, got, truth)
        assert got.x0 <= x <= got.x1
        assert got.y0 <= y <= got.y1
        grown += got.area > 1.5 * part.area
    assert grown >= 2  # the point alone gave a part on most of these frames
