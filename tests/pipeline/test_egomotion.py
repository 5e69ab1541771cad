"""GlobalShift (the camera's own motion as one translation) and BoxTracker's stabilised mode."""

from __future__ import annotations

import numpy as np
import pytest

from server.pipeline.egomotion import GlobalShift
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box
from tests.pipeline.sim_scenes import h264_roundtrip, sim_sequence


def ground(h: int = 900, w: int = 1300, seed: int = 0) -> np.ndarray:
    """A textured ground (smoothed noise, RGB uint8) larger than a 640x480 view."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (0, 0), 2.0)
    return cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)


def test_measures_a_translation_and_refuses_unrelated_frames() -> None:
    g = ground()
    shift = GlobalShift()
    assert shift.measure(g[100:580, 100:740]) is None  # the first frame: nothing to compare with
    dx, dy = shift.measure(
        g[107:587, 88:728]
    )  # the view moved 12 px right, 7 px down: the ground went left/up
    assert (dx, dy) == pytest.approx((12.0, -7.0), abs=1.0)
    assert shift.measure(ground(seed=1)[:480, :640]) is None  # another place entirely
    assert shift.response < 0.5


def test_stabilised_tracker_keeps_a_target_through_a_pan_that_outruns_its_window() -> None:
    """The camera pans 30 px a frame while the target walks the other way on the ground: it stays put in the
    image, so the shifted view carries it out of the tracker's canvas and the tracker must re-anchor."""
    g = ground()
    rng = np.random.default_rng(5)
    patch = rng.integers(0, 255, (48, 48, 3), dtype=np.uint8)
    frames = []
    for k in range(20):
        x0 = 40 + 30 * k
        view = g[200:680, x0 : x0 + 640].copy()
        view[216:264, 296:344] = patch
        frames.append(view)
    truth = Box(296, 216, 344, 264)
    tracker = BoxTracker(stabilise=True)
    tracker.init(frames[0], truth)
    for view in frames[1:]:
        ok, box = tracker.update(view)
        assert ok, tracker.failure
        assert iou(box, truth) > 0.7
        assert abs(tracker._offset[0]) < 320  # re-anchored before the view lost the target


@pytest.fixture(scope="module", params=[0.0, -0.08], ids=["pinhole", "lens"])
def braking(request: pytest.FixtureRequest) -> tuple[list[np.ndarray], list[Box | None]]:
    """tar-sim's sensor camera over H.264: a following drone over the grey turtle on grass pitches 11 degrees
    to brake, then back to start (at the simulator's attitude lag). From the first frame the target shows.
    With the pinhole (the default camera) and through a wide-angle lens's barrel distortion."""
    seq = list(
        sim_sequence("turtle_sine", 240, alt_m=6.0, sensor=True, tilt_steps=((4.0, 11.0), (6.0, -11.0)),
                     distortion_k1=request.param)
    )  # fmt: skip
    k0 = next(i for i, (_, b) in enumerate(seq) if b is not None)
    return h264_roundtrip([im for im, _ in seq])[k0:], [b for _, b in seq][k0:]


def _every_second(tracker: BoxTracker, images: list, truth: list) -> tuple[int, float]:
    tracker.init(images[0], truth[0])
    fails, ious = 0, []
    for image, t in list(zip(images, truth, strict=True))[2::2]:  # a fast path at half the camera's rate
        ok, box = tracker.update(image)
        if t is not None:
            fails += not ok
            ious.append(iou(box, t))
    return fails, float(np.mean(ious))


def test_stabilised_tracker_holds_a_braking_drones_target_where_the_plain_one_fails(braking) -> None:
    images, truth = braking
    plain_fails, plain_iou = _every_second(BoxTracker(stabilise=False), images, truth)
    fails, mean_iou = _every_second(BoxTracker(stabilise=True), images, truth)
    assert plain_fails > 5 or plain_iou < 0.5, (plain_fails, plain_iou)  # the camera's motion, untreated
    assert fails == 0
    assert mean_iou > max(0.65, plain_iou + 0.2), (mean_iou, plain_iou)
