"""The session's frame buffer and catch-up: they must know where the buffered frames stop continuing."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from server.pipeline.calibration import Calibration
from server.pipeline.candidates import size_consistent
from server.pipeline.detect import Detector
from server.pipeline.geometry import GeometryMatcher
from server.pipeline.jobs import run_job
from server.pipeline.policy import TrackPolicy
from server.pipeline.quickfind import appearance_crop
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Frame
from server.pipeline.worker import FrameBuffer, Job, Result, catch_up, caught_up
from tests.pipeline import scenes


def _run(job: Job, detector: object, buf: FrameBuffer, policy: TrackPolicy | None = None) -> Result:
    """A job as the session's worker runs it: the models, then the tracker its box wants."""
    return caught_up(run_job(job, detector, policy), job, buf, lambda: BoxTracker("csrt"), 6)


MOTION = scenes.linear_motion((200, 240), (400, 240), (1.0, 1.0))


def _scene(n: int) -> tuple[list[Frame], list[Box]]:
    seq = list(scenes.sequence(n, distractors=(), motion=MOTION))
    return [Frame(image, i, i / 30.0, i / 30.0) for i, (image, _) in enumerate(seq)], [t for _, t in seq]


def _buffered(n: int) -> tuple[list[Frame], list[Box], FrameBuffer]:
    """_scene(n) with all its frames in a 90-frame buffer (the session's catch-up source)."""
    frames, truth = _scene(n)
    buf = FrameBuffer(90)
    for f in frames:
        buf.append(f)
    return frames, truth, buf


def test_since_reports_frames_that_left_the_buffer() -> None:
    buf = FrameBuffer(5)
    image = np.zeros((4, 4, 3), np.uint8)
    for i in range(12):
        buf.append(Frame(image, i, i / 30.0, i / 30.0))
    frames, gap = buf.since(9)
    assert [f.index for f in frames] == [10, 11]
    assert not gap
    frames, gap = buf.since(3)  # frames 4..6 are gone: 7.. do not continue frame 3
    assert [f.index for f in frames] == [7, 8, 9, 10, 11]
    assert gap


def test_since_reports_marked_stream_breaks() -> None:
    buf = FrameBuffer(50)
    image = np.zeros((4, 4, 3), np.uint8)
    for i in range(10):
        buf.append(Frame(image, i, 0.0, i / 30.0 + (5.0 if i >= 6 else 0.0)))
    assert not buf.since(4)[1]  # a late frame alone is no break (offline callers wait between frames)
    buf.mark_break(6)
    assert buf.since(4)[1]  # the break lies after frame 4
    assert not buf.since(6)[1]  # frames 7.. continue frame 6


def test_catch_up_follows_continuous_frames_and_refuses_a_gap() -> None:
    frames, truth, buf = _buffered(40)
    tracker, done = catch_up(BoxTracker("csrt"), frames[0], truth[0], buf, steps=6)
    assert tracker is not None
    assert done >= 37  # the last frame or two are left to the fast path
    assert iou(tracker.box, truth[done]) > 0.5
    buf.mark_break(21)
    tracker, done = catch_up(BoxTracker("csrt"), frames[0], truth[0], buf, steps=6)
    assert tracker is None  # it never steps across the break
    assert done == 0


@pytest.mark.parametrize(
    ("n", "px_per_frame", "height_px"),
    [
        # A 40 px target moving 8 px a frame, 45 frames behind (a 1.4 s detection): a tracker stepped only
        # on every 8th frame lost it at the first step; every 2nd frame keeps it.
        (45, 8, 40),
        # A result 190 frames late (a 6 s acquisition beside a busy page) is carried to the newest frames,
        # not handed over 70 frames behind for one blind jump on the fast path (a step budget did that).
        (190, 2, 50),
    ],
)
def test_catch_up_carries_a_moving_target_through_a_long_backlog_to_the_present(
    n: int, px_per_frame: int, height_px: int
) -> None:
    motion = scenes.linear_motion((100, 150), (100 + px_per_frame * (n - 1), 300), (1.0, 1.0))
    seq = list(scenes.sequence(n, target="cup", distractors=(), motion=motion, target_height_px=height_px))
    frames = [Frame(image, i, i / 30.0, i / 30.0) for i, (image, _) in enumerate(seq)]
    buf = FrameBuffer(n + 10)
    for f in frames:
        buf.append(f)
    tracker, done = catch_up(BoxTracker("csrt"), frames[0], seq[0][1], buf, steps=6)
    assert tracker is not None
    assert done >= n - 3
    assert iou(tracker.box, seq[done][1]) > 0.5


def test_a_cancelled_catch_up_gives_up_before_its_next_step() -> None:
    """A new query or a clear sets the running job's `cancelled`: its catch-up stops stepping the old
    target's tracker (it ran on to the present, up to the buffer's 6 s of frames, before)."""
    frames, truth, buf = _buffered(40)
    stop = threading.Event()
    stop.set()
    tracker, done = catch_up(BoxTracker("csrt"), frames[0], truth[0], buf, steps=6, stop=stop)
    assert tracker is None
    assert done == 0


@pytest.mark.slow
@pytest.mark.models
def test_a_check_job_is_dino_only_unless_the_map_peaks_elsewhere(segmenter, describer) -> None:
    frames, truth, buf = _buffered(12)
    query = Detector(None, describer).describe_box(frames[0], truth[0])
    on = Job("check", 0, frames[10], box=truth[10], query_vec=query, accept=0.6, drift=True)
    result = _run(on, Detector(None, describer), buf)  # no SAM at all
    assert result.descriptor is not None
    assert result.tracker is None
    assert float(result.descriptor @ query) > 0.8
    assert result.score is not None
    assert result.score > 0.8
    t = truth[10]
    ground = Box(t.x0, t.y1 + 60, t.x1, t.y1 + 60 + (t.y1 - t.y0))  # the tracker slid onto the ground
    off = Job("check", 0, frames[10], box=ground, query_vec=query, accept=0.6, drift=True)
    result = _run(off, Detector(segmenter, describer), buf)
    assert result.descriptor is not None
    assert float(result.descriptor @ query) < 0.5  # ground, not the object
    assert result.tracker is not None  # re-centred on the object:
    assert iou(result.box, truth[10]) > 0.5


class _DriftDetector:
    """A detector whose map always peaks elsewhere, with a look-alike detection at (300, 200)."""

    def __init__(self, tracked_match: float, found_score: float) -> None:
        self.tracked_match, self.found_score = tracked_match, found_score

    def describe_box(self, frame: Frame, box: Box) -> np.ndarray:
        return np.ones(4, np.float32) / 2.0

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        return self.tracked_match

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool:
        return True

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list:
        from server.pipeline.detect import Detection
        from server.pipeline.types import Mask

        mask = np.zeros((frame.height, frame.width), bool)
        mask[200:230, 300:330] = True
        return [Detection(Box(300, 200, 330, 230), Mask(mask, 0.9), self.found_score, 0, None)]


@pytest.mark.parametrize(("tracked", "recentred"), [(0.85, False), (0.4, True)])
def test_a_drift_check_recentres_only_on_a_clearly_better_match(tracked: float, recentred: bool) -> None:
    frames, _, buf = _buffered(4)
    job = Job("check", 0, frames[1], box=Box(100, 100, 130, 130), query_vec=np.ones(4, np.float32) / 2.0,
              accept=0.8, drift=True)  # fmt: skip
    result = _run(job, _DriftDetector(tracked, 0.92), buf)
    assert (result.box is not None) == recentred  # a 0.92 look-alike is no reason to leave a 0.85 match
    assert result.score == pytest.approx(0.92 if recentred else tracked)


class _PeaksOnTarget:
    """The map peaks elsewhere than the tracked box, at the truth centre; DINO matches a box on the truth at
    0.9, any other at `tracked_match`; `detect` (SAM) is counted and finds nothing."""

    def __init__(self, truth: Box, tracked_match: float) -> None:
        self.truth, self.tracked_match, self.detections = truth, tracked_match, 0

    def describe_box(self, frame: Frame, box: Box) -> np.ndarray:
        return np.ones(4, np.float32) / 2.0

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        return 0.9 if iou(box, self.truth) > 0.5 else self.tracked_match

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool:
        return True

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list:
        return [(*self.truth.center, 0.9)]

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list:
        self.detections += 1
        return []


@pytest.mark.parametrize(("tracked_match", "quick"), [(0.5, True), (0.85, False)])
def test_a_drift_check_recentres_on_the_anchor_at_a_peak_without_sam(
    tracked_match: float, quick: bool
) -> None:
    """A check whose map peaks away from the slid box places the anchor there first (DINO + correlation):
    a re-centring through SAM took 5 s live while the drone followed the slid box. Only a clearly better
    match (policy.drift_margin) moves it; otherwise the detector still gets its say."""
    frames, truth, buf = _buffered(12)
    t = truth[8]
    slid = Box(t.x1 + 20, t.y0, t.x1 + 20 + (t.x1 - t.x0), t.y1)  # beside the target, on the ground
    det = _PeaksOnTarget(t, tracked_match)
    job = Job("check", 0, frames[8], box=slid, query_vec=np.ones(4, np.float32) / 2.0, accept=0.6,
              drift=True, appearance=appearance_crop(frames[0].image, truth[0]))  # fmt: skip
    # drift_own_ncc -1: the slid box's own correlation never sends it to _appearance_drift, so only the
    # peak-elsewhere path can move it
    result = _run(job, det, buf, TrackPolicy(drift_own_ncc=-1.0))
    assert (result.tracker is not None) is quick
    assert det.detections == (0 if quick else 1)
    if quick:
        assert iou(result.box, t) > 0.5
        assert result.box_score == pytest.approx(tracked_match)  # the slid box's own match stays known


@pytest.mark.parametrize(("target_mean", "moved"), [(0.55, False), (0.9, True)])
def test_a_check_moves_the_tracker_off_a_box_only_when_that_box_fails_its_check(
    target_mean: float, moved: bool
) -> None:
    """Real footage (vtest_exit): the man stood still and turned, and a walking look-alike matched the query
    better (0.85-0.90 against his 0.64-0.67, which his calibrated model still held to be him) and correlated
    with his anchor better; the check re-centred the tracker on the look-alike. A box that passes its check
    (the target's model, TrackPolicy.check_passes) stays, whatever peaks elsewhere; one that fails moves."""
    frames, truth, buf = _buffered(12)
    t = truth[8]
    tracked = Box(t.x1 + 20, t.y0, t.x1 + 20 + (t.x1 - t.x0), t.y1)
    det = _PeaksOnTarget(t, 0.5)  # the tracked box matches 0.5, the peak elsewhere 0.9
    cal = Calibration(target_mean, 0.2, 0.1, 0.3, 5, 20, np.zeros((0, 4), np.float32))
    job = Job("check", 0, frames[8], box=tracked, query_vec=np.ones(4, np.float32) / 2.0, accept=0.6,
              drift=True, appearance=appearance_crop(frames[0].image, truth[0]), calibration=cal)  # fmt: skip
    result = _run(job, det, buf, TrackPolicy(drift_own_ncc=-1.0))
    assert (result.tracker is not None) is moved
    if not moved:
        assert result.box is None
        assert result.score == pytest.approx(0.5)
        assert det.detections == 0  # nor did SAM look elsewhere


@pytest.mark.slow
@pytest.mark.models
def test_a_search_with_a_known_appearance_finds_the_target_without_sam(describer) -> None:
    """Real DINO, no segmenter at all: the box can only come from the quick path (quickfind)."""
    frames, truth, buf = _buffered(30)
    det = Detector(None, describer)
    query = det.describe_box(frames[0], truth[0])
    appearance = appearance_crop(frames[0].image, truth[0])
    geometry = GeometryMatcher()
    size = (truth[0].x1 - truth[0].x0, truth[0].y1 - truth[0].y0)
    job = Job("search", 0, frames[20], query_vec=query, accept=0.6, appearance=appearance, full=False,
              size_refs=(size,), geometry=geometry)  # fmt: skip
    result = _run(job, det, buf)
    assert result.box is not None
    assert iou(result.box, truth[20]) > 0.6
    assert result.tracker is not None
    assert result.mask is None
    # the job told its keypoint matcher what DINO's pass on the frame cost: SIFT's budget follows it
    assert det.last_timings_ms["features"] > 0.0
    assert geometry.budget_ms == det.last_timings_ms["features"]


class _NoDetect:
    """Peaks nowhere; detect must not be called by a quick-only pass."""

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list:
        return []

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list:
        raise AssertionError("a quick-only search pass ran the detector")


def test_a_quick_only_search_pass_never_runs_the_detector() -> None:
    frames, _ = _scene(4)
    buf = FrameBuffer(90)
    job = Job("search", 0, frames[1], query_vec=np.ones(4, np.float32) / 2.0, accept=0.8, full=False,
              appearance=np.full((30, 30), 128, np.uint8))  # fmt: skip
    result = _run(job, _NoDetect(), buf)
    assert result.box is None


class _PeakAt:
    """Peaks at the truth centre of the job's frame; DINO matches any box there at `match`."""

    def __init__(self, truth: Box, match: float) -> None:
        self.truth, self.match = truth, match

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list:
        return [(*self.truth.center, 0.9)]

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        return self.match if iou(box, self.truth) > 0.5 else 0.1


@pytest.mark.parametrize(("accept", "found"), [(0.72, False), (0.66, True), (0.75, False)])
def test_a_quick_hit_is_held_to_the_searchs_threshold(accept: float, found: bool) -> None:
    """DINO matches the anchor-placed box at 0.70; a search accepts at its (calibrated) threshold."""
    frames, truth, buf = _buffered(12)
    appearance = appearance_crop(frames[0].image, truth[0])
    job = Job("search", 0, frames[8], query_vec=np.ones(4, np.float32) / 2.0, accept=accept, full=False,
              appearance=appearance)  # fmt: skip
    result = _run(job, _PeakAt(truth[8], 0.70), buf)
    assert (result.box is not None) is found
    if found:
        assert iou(result.box, truth[8]) > 0.5


@pytest.mark.parametrize(
    ("w", "h", "ok"), [(50, 50, True), (15, 54, False), (80, 80, True), (100, 100, False)]
)
def test_a_search_detection_must_have_about_the_last_good_size(w: float, h: float, ok: bool) -> None:
    assert size_consistent(Box(0, 0, w, h), ((53.0, 53.0),)) is ok
    assert size_consistent(Box(0, 0, w, h), ())
    assert size_consistent(Box(0, 0, w, h), ((53.0, 53.0), (w, h)))  # any reference will do
    assert not size_consistent(Box(0, 0, 15, 54), ((53.0, 53.0), (100.0, 100.0)))


class _AnchorDetector(_DriftDetector):
    """_DriftDetector plus DINO peaks at given pixels (for quickfind)."""

    def __init__(self, tracked_match: float, found_score: float, peaks: list[tuple[float, float]]) -> None:
        super().__init__(tracked_match, found_score)
        self._peaks = peaks

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list[tuple[float, float, float]]:
        return [(x, y, 0.8) for x, y in self._peaks[:k]]


def _check_job(frame: Frame, box: Box, anchor: np.ndarray | None) -> Job:
    return Job("check", 0, frame, box=box, query_vec=np.ones(4, np.float32) / 2.0, accept=0.8, drift=True,
               appearance=anchor)  # fmt: skip


def test_with_an_anchor_a_look_alike_elsewhere_does_not_pull_the_tracker_away() -> None:
    frames, truth, buf = _buffered(4)
    anchor = appearance_crop(frames[0].image, truth[0])
    det = _AnchorDetector(0.4, 0.92, peaks=[])  # DINO prefers the grass at (300, 200)
    kept = _run(_check_job(frames[1], truth[1], anchor), det, buf)
    assert kept.tracker is None  # the tracked box looks like the anchor; the look-alike does not
    moved = _run(_check_job(frames[1], truth[1], None), det, buf)
    assert moved.tracker is not None  # without an anchor DINO alone decides (as before)


def test_a_box_that_lost_the_anchors_look_moves_to_where_quickfind_places_it() -> None:
    frames, truth, buf = _buffered(4)
    anchor = appearance_crop(frames[0].image, truth[0])
    t = truth[1]
    centre = ((t.x0 + t.x1) / 2, (t.y0 + t.y1) / 2)
    ground = Box(t.x0, t.y1 + 80, t.x1, t.y1 + 80 + (t.y1 - t.y0))  # the tracker slid onto the ground
    det = _AnchorDetector(0.85, 0.5, peaks=[centre])
    result = _run(_check_job(frames[1], ground, anchor), det, buf)
    assert result.tracker is not None
    assert iou(result.box, t) > 0.6


class _OneRegion:
    """match_in_box: `own` inside `region`, elsewhere grass at about 0.24 +- 0.02 (repeatable by place)."""

    def __init__(self, region: Box, own: float) -> None:
        self.region, self.own = region, own

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        if iou(box, self.region) > 0.5:
            return self.own
        return 0.25 + 0.035 * float(np.sin(box.x0 * 0.37 + box.y0 * 0.11))


@pytest.mark.parametrize(("kind", "accepted"), [("search", False), ("check", True)])
def test_a_search_candidate_stands_out_at_the_prior_of_its_own_size(kind: str, accepted: bool) -> None:
    """A 45 px region at 0.34 among grass at 0.24 +- 0.02 stands out of its frame at even odds, but a
    search's candidate is one of the frame's ~150 places of its size: refused there, whatever prior the
    job carries (the target's size may be unknown: a picture's refused region left none)."""
    from server.pipeline.candidates import acceptable

    region = Box(300, 200, 345, 245)
    frame = Frame(np.zeros((480, 640, 3), np.uint8), 3, 0.1)
    job = Job(kind, 1, frame, query_vec=np.ones(384, np.float32), stand_out=0.9, prior=0.5)
    tried: list[str] = []
    assert acceptable(job, _OneRegion(region, 0.34), region, 0.34, tried) is accepted  # type: ignore[arg-type]
    assert accepted or "does not stand out" in tried[0]
