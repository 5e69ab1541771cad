"""TrackSession's state machine on real-photo scenes, with a fake detector that knows the truth.

The real-model test (auto level re-acquiring after an occlusion among look-alikes) is at the end.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from server.pipeline.detect import Detection, QueryEncoding
from server.pipeline.errors import QueryError
from server.pipeline.session import TrackSession
from server.pipeline.track import BoxTracker, iou
from server.pipeline.types import Box, Click, Frame, Mask, RedetectLevel, Template, TrackState, TrackStatus
from server.pipeline.worker import Job
from tests.pipeline import scenes

TARGET = np.eye(384, dtype=np.float32)[0]
OTHER = np.eye(384, dtype=np.float32)[1]


@dataclass
class FakeDetector:
    """Answers from the scene's truth boxes: the target's descriptor only where the target is."""

    truth: dict[int, Box | None]
    delay_s: float = 0.0
    blind: bool = False  # describe_region never sees the target (forces failed verification)
    gate: threading.Event | None = None  # encode waits for it (a slow acquisition, as long as a test likes)
    offset: tuple[float, float] = (0.0, 0.0)  # encode's box is the truth shifted by this (a wrong lock)
    fail: str | None = None  # "encode" | "describe" | "detect": raise there
    calls: list[str] = field(default_factory=list)
    encoded_on: int = -1  # the frame of the last encode
    lock: threading.Lock = field(default_factory=threading.Lock)

    def _enter(self, name: str) -> None:
        with self.lock:
            self.calls.append(name)
        time.sleep(self.delay_s)
        if self.fail == name:
            raise RuntimeError(f"fake {name} failure")

    def _mask(self, frame: Frame, box: Box) -> Mask:
        m = np.zeros((frame.height, frame.width), bool)
        m[int(box.y0) : int(box.y1), int(box.x0) : int(box.x1)] = True
        return Mask(m, 0.95)

    def encode(self, frame: Frame, query) -> QueryEncoding:
        self._enter("encode")
        if self.gate is not None:
            assert self.gate.wait(30.0)
        truth = self.truth.get(frame.index)
        self.encoded_on = frame.index
        if isinstance(query, Click):
            query.validate(frame.width, frame.height)
            if truth is None or iou(Box(query.x - 1, query.y - 1, query.x + 1, query.y + 1), truth) == 0:
                raise QueryError("the click hits no object")
            box = truth
        else:
            box = query.clipped(frame.width, frame.height)
        dx, dy = self.offset
        box = Box(box.x0 + dx, box.y0 + dy, box.x1 + dx, box.y1 + dy)
        return QueryEncoding(TARGET, self._mask(frame, box), box, 0.95)

    def describe_region(self, frame: Frame, box: Box) -> QueryEncoding:
        self._enter("describe")
        on_target = not self.blind and iou(box, self.truth.get(frame.index)) > 0.3
        return QueryEncoding(TARGET if on_target else OTHER, self._mask(frame, box), box, 0.9)

    def describe_box(self, frame: Frame, box: Box) -> np.ndarray:
        own = frame.index == self.encoded_on  # the acquisition's own frame: part of encoding, not a check
        if not own:
            self._enter("describe")
        return self._seen(frame, box, own)

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        return float(self._seen(frame, box, frame.index == self.encoded_on) @ descriptor)

    def _seen(self, frame: Frame, box: Box, own: bool) -> np.ndarray:
        on_target = (own or not self.blind) and iou(box, self.truth.get(frame.index)) > 0.3
        return TARGET if on_target else OTHER

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool:
        return True  # let every drift check detect (the real one skips it when the map peaks in the box)

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list[tuple[float, float, float]]:
        truth = self.truth.get(frame.index)
        if truth is None or self.blind or float(descriptor @ TARGET) < 0.6:
            return []
        return [((truth.x0 + truth.x1) / 2.0, (truth.y0 + truth.y1) / 2.0, 0.9)][:k]

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list[Detection]:
        self._enter("detect")
        truth = self.truth.get(frame.index)
        if truth is None or float(descriptors[0] @ TARGET) < 0.6:
            return []
        return [Detection(truth, self._mask(frame, truth), float(descriptors[0] @ TARGET), 0, None)]


def make_frames(n: int, **kw) -> tuple[list[Frame], dict[int, Box | None]]:
    frames, truth = [], {}
    for i, (image, box) in enumerate(scenes.sequence(n, **kw)):
        frames.append(Frame(image, i, i / 30.0))
        truth[i] = box
    return frames, truth


def feed(session: TrackSession, frames: list[Frame], every: int = 3) -> list[tuple[TrackState, float]]:
    """Feed frames, letting the worker finish its job every `every` frames (see feed_lockstep).

    Returns:
        (state, seconds the update call took) per frame.
    """
    out = []
    for k, frame in enumerate(frames):
        t0 = time.perf_counter()
        state = session.update(frame)
        out.append((state, time.perf_counter() - t0))
        if k % every == 0:
            assert session.wait_worker(60.0)
    return out


@pytest.fixture(scope="module")
def occluded() -> tuple[list[Frame], dict[int, Box | None]]:
    return make_frames(150, occlusion=(45, 85), motion=scenes.ellipse_motion(rx=80, ry=40))


def _click(box: Box) -> Click:
    return Click(*box.center)


def _session(detector, level: RedetectLevel, **kw) -> TrackSession:
    kw = {"tau_frames": 5, "loss_checks": 2, **kw}
    return TrackSession(detector, redetect=level, **kw)


def test_a_box_query_is_tracked_from_the_frame_it_was_drawn_on() -> None:
    frames, truth = make_frames(40, motion=scenes.ellipse_motion(rx=60, ry=30))
    det = FakeDetector(truth, gate=threading.Event())  # the models take as long as the test likes
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = [session.update(f) for f in frames[:20]]
        assert all(s.state == TrackStatus.TRACKING and s.phase == "confirming" for s in out)
        assert all(iou(s.box, truth[s.frame]) > 0.6 for s in out)
        assert out[0].score == 1.0  # the operator's own box, until a check says otherwise
        assert out[-1].phase_s == pytest.approx(19 / 30.0)
        det.gate.set()
        rest = feed(session, frames[20:], every=1)
    assert rest[-1][0].phase == "tracking"  # the first check, after the descriptors came, verified it
    assert 0.5 <= rest[-1][0].score <= 1.0
    assert all(iou(s.box, truth[s.frame]) > 0.6 for s, _ in rest)


def test_slow_worker_never_stalls_the_fast_path() -> None:
    frames, truth = make_frames(300, motion=scenes.ellipse_motion(rx=60, ry=30))  # 10 s of room
    det = FakeDetector(truth, delay_s=1.0)
    out, stamps = [], []
    with _session(det, RedetectLevel.AUTO) as session:
        start = time.monotonic()
        session.set_queries([_click(truth[0])])  # a click waits for its acquisition
        for frame in frames:  # live pace (30 fps) until a while after tracking started
            t0 = time.perf_counter()
            out.append(session.update(frame))
            stamps.append((time.monotonic() - start, time.perf_counter() - t0))
            if out[-1].state == TrackStatus.TRACKING and len([s for s in out if s.state == "tracking"]) > 15:
                break
            time.sleep(max(0.0, start + len(out) / 30.0 - time.monotonic()))
    took = [dt for _, dt in stamps]
    assert max(took) < 0.9  # an update that waited for the worker would take >= 1 s
    assert float(np.median(took)) < 0.1
    states = [s.state for s in out]
    assert states[0] == TrackStatus.ACQUIRING
    assert states[-1] == TrackStatus.TRACKING
    first = states.index(TrackStatus.TRACKING)
    assert stamps[first][0] >= 1.0  # the 1 s acquisition lands later, frames kept flowing meanwhile
    assert first >= 10
    box, t = out[-1].box, truth[out[-1].frame]
    assert t.x0 < box.center[0] < t.x1  # caught up with the object that moved meanwhile
    assert t.y0 < box.center[1] < t.y1
    # Single-slot queue: a 1 s worker runs about one job per second, never a backlog.
    jobs = [c for c in det.calls if c != "detect"]  # a check job describes, then detects on the same frame
    assert len(jobs) <= stamps[-1][0] + 1
    assert out[-1].latency_ms["worker"] >= 1000.0


def test_auto_reacquires_after_occlusion(occluded) -> None:
    frames, truth = occluded
    det = FakeDetector(truth, delay_s=0.05)
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
    states = [s.state for s, _ in out]
    assert TrackStatus.LOST in states[45:90]
    assert TrackStatus.REDETECTING in states[45:90]
    assert states.index(TrackStatus.LOST) < states.index(TrackStatus.REDETECTING)
    back = [i for i in range(85, 150) if states[i] == TrackStatus.TRACKING]
    assert back
    assert back[0] < 110
    assert all(iou(out[i][0].box, truth[i]) > 0.5 for i in range(130, 150))
    assert out[-1][0].redetections >= 1
    for s, _ in out[45:85]:  # hidden: never "tracking" the occluder for long, never reporting a box lost
        assert s.box is None or s.state == TrackStatus.TRACKING


def test_a_searchs_pick_is_verified_at_its_prior_and_not_re_centred(occluded) -> None:
    """After the occlusion a search picks the target again: its first check judges the pick at the search's
    prior (one of the frame's target-sized places) and does not look for the target elsewhere (that is
    the search's work: a failing pick goes back to it); the checks of the verified track may re-centre,
    at equal priors."""
    frames, truth = occluded
    det = FakeDetector(truth)
    checks: list[tuple[str, Job]] = []
    with _session(det, RedetectLevel.AUTO) as session:
        submit = session._worker.submit

        def record(job: Job) -> None:
            if job.kind == "check":
                checks.append((session._phase.value, job))
            submit(job)

        session._worker.submit = record  # type: ignore[method-assign]
        session.set_queries([truth[0]])
        feed(session, frames)
    picks = [j for phase, j in checks if phase == "verifying"]
    tracked = [j for phase, j in checks if phase == "tracking"]
    assert picks
    assert tracked
    assert all(not j.drift and j.prior < 0.5 for j in picks), [(j.drift, j.prior) for j in picks]
    assert all(j.drift and j.prior == 0.5 for j in tracked)


def _flaky_tracker(monkeypatch: pytest.MonkeyPatch, frames: list[Frame], fail_on: set[int]) -> None:
    """The session's trackers report failure on the fast path's update of frames `fail_on` (a real CSRT
    otherwise): a tracker that drops a target in plain view, as CSRT does with small fast ones."""
    import server.pipeline.session as session_module

    failing = {id(frames[i].image) for i in fail_on}

    class Flaky(BoxTracker):
        def update(self, image: np.ndarray) -> tuple[bool, Box | None]:
            ok, box = super().update(image)
            return (False, None) if id(image) in failing else (ok, box)

    monkeypatch.setattr(session_module, "BoxTracker", Flaky)


def test_a_tracker_failure_in_plain_view_is_bridged_by_the_anchor(monkeypatch: pytest.MonkeyPatch) -> None:
    motion = scenes.linear_motion((200, 200), (420, 280), (1.0, 1.1))
    frames, truth = make_frames(70, distractors=(), motion=motion)
    _flaky_tracker(monkeypatch, frames, {40, 41, 55})
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
    for i in (40, 41, 55):  # restarted beside its last box, on the target, in the same frame
        assert out[i][0].state == TrackStatus.TRACKING, i
        assert iou(out[i][0].box, truth[i]) > 0.5, i
    assert all(s.state == TrackStatus.TRACKING for s, _ in out[30:])
    assert out[-1][0].redetections == 0  # never lost, never searched


def test_a_box_querys_tracker_failing_before_its_descriptors_came_is_bridged_by_its_own_crop(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    motion = scenes.linear_motion((200, 200), (420, 280), (1.0, 1.1))
    frames, truth = make_frames(40, distractors=(), motion=motion)
    _flaky_tracker(monkeypatch, frames, {10})
    det = FakeDetector(truth, gate=threading.Event())  # the descriptors have not come yet
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = [session.update(f) for f in frames[:20]]
        det.gate.set()
    assert all(s.state == TrackStatus.TRACKING and s.phase == "confirming" for s in out)
    assert iou(out[10].box, truth[10]) > 0.5  # restarted beside its last box, on the target


def test_without_the_anchor_or_at_the_operator_level_a_tracker_failure_is_a_loss(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    frames, truth = make_frames(50, distractors=(), motion=scenes.ellipse_motion(rx=60, ry=30))
    _flaky_tracker(monkeypatch, frames, {40})
    with _session(FakeDetector(truth), RedetectLevel.OPERATOR) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
    assert out[40][0].state == TrackStatus.LOST


def test_operator_level_waits_in_lost_until_a_new_query(occluded) -> None:
    frames, truth = occluded
    det = FakeDetector(truth, delay_s=0.05)
    with _session(det, RedetectLevel.OPERATOR) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames[:120])
        states = [s.state for s, _ in out]
        lost_at = states.index(TrackStatus.LOST)
        assert lost_at < 90
        assert set(states[lost_at:]) == {TrackStatus.LOST}
        assert all(s.box is None for s, _ in out[lost_at:])
        assert "detect" not in det.calls
        cx, cy = truth[120].center
        session.set_queries([Click(cx, cy)])
        rest = feed(session, frames[120:])
    assert rest[0][0].state == TrackStatus.ACQUIRING
    assert rest[-1][0].state == TrackStatus.TRACKING
    assert iou(rest[-1][0].box, truth[149]) > 0.5


@pytest.mark.parametrize(("level", "lost"), [(RedetectLevel.TRACKER, False), (RedetectLevel.OPERATOR, True)])
def test_failed_verification_is_loss_except_at_tracker_level(level: RedetectLevel, lost: bool) -> None:
    frames, truth = make_frames(60, motion=scenes.ellipse_motion(rx=60, ry=30))
    det = FakeDetector(truth, blind=True)  # the tracked region never looks like the query
    with _session(det, level, tau_frames=3) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
    states = [s.state for s, _ in out]
    assert TrackStatus.REDETECTING not in states
    if lost:  # the operator's box never verifies: dropped after its first check, never tracked again
        dropped = states.index(TrackStatus.ACQUIRING)
        assert dropped < 10
        assert all(s.box is None for s, _ in out[dropped:])
        assert out[dropped][0].phase == "acquire_search"
    else:
        assert states[-1] == TrackStatus.TRACKING
        assert out[-1][0].score is not None
        assert out[-1][0].score < 0.5


def test_tracker_level_reports_lost_when_the_tracker_fails_and_never_redetects() -> None:
    motion = scenes.linear_motion((320, 240), (900, 240), (1.0, 1.0))
    frames, truth = make_frames(60, distractors=(), motion=motion)
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.TRACKER, tracker="csrt") as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
    states = [s.state for s, _ in out]
    assert TrackStatus.TRACKING in states
    assert states[-1] == TrackStatus.LOST
    assert out[-1][0].box is None
    assert "detect" not in det.calls


def test_worker_exceptions_become_errors_not_crashes() -> None:
    frames, truth = make_frames(40, motion=scenes.ellipse_motion(rx=40, ry=20))
    det = FakeDetector(truth, fail="describe")
    with _session(det, RedetectLevel.AUTO, tau_frames=2) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames)
        assert out[-1][0].state == TrackStatus.TRACKING  # the fast path kept going
        assert "fake describe failure" in (session.error or "")
        det.fail = "encode"
        session.set_queries([truth[39]])
        session.wait_worker()
        out = feed(session, frames[:5])
        assert out[-1][0].state == TrackStatus.IDLE
        assert "fake encode failure" in (session.error or "")


def test_clear_and_bad_click() -> None:
    frames, truth = make_frames(20, motion=scenes.ellipse_motion(rx=40, ry=20))
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        assert session.update(frames[0]).state == TrackStatus.IDLE
        session.set_queries([Click(5, 5)])  # grass: the fake finds no object there
        out = feed(session, frames[1:10])
        assert out[-1][0].state == TrackStatus.IDLE
        assert "no object" in (session.error or "")
        session.set_queries([truth[10]])
        feed(session, frames[10:15])
        session.clear()
        assert session.update(frames[15]).state == TrackStatus.IDLE
    with pytest.raises(ValueError, match="at least one"):
        session.set_queries([])


# ---- carrying results forward, early verification, stream breaks -----------------------------------------


@pytest.fixture(scope="module")
def moving() -> tuple[list[Frame], dict[int, Box | None]]:
    """The cat crossing the frame: its box on frame 0 and on frame 30 do not overlap."""
    motion = scenes.linear_motion((130, 240), (530, 240), (1.0, 1.0))
    frames, truth = make_frames(90, distractors=(), motion=motion)
    assert iou(truth[0], truth[30]) == 0.0
    return frames, truth


def _assert_on_target(out: list[tuple[TrackState, float]], truth: dict[int, Box | None]) -> None:
    for s, _ in out:
        if s.state == TrackStatus.TRACKING:
            assert iou(s.box, truth[s.frame]) > 0.3, s


def _stale_click(frames: list[Frame], truth: dict[int, Box | None], det: FakeDetector) -> list[TrackState]:
    """A click on frame 0 whose acquisition is held for 30 frames by a 10-frame buffer: it comes back
    stale (its frame left the buffer) and is applied on frame 30."""
    with _session(det, RedetectLevel.AUTO, buffer_frames=10) as session:
        session.set_queries([_click(truth[0])])
        waiting = [(session.update(f), 0.0) for f in frames[:30]]  # acquisition blocked for 30 frames
        det.gate.set()
        assert session.wait_worker(30.0)
        out = waiting + feed(session, frames[30:])
    states = [s.state for s, _ in out]
    assert set(states[:30]) == {TrackStatus.ACQUIRING}  # nothing tracked before the result came
    assert states[-1] == TrackStatus.TRACKING
    _assert_on_target(out, truth)  # never at the stale box: it does not overlap the target from frame 30
    assert out[-1][0].redetections == 0  # finishing an acquisition is not a re-detection
    assert TrackStatus.LOST not in states
    return [s for s, _ in out]


def test_a_result_older_than_the_buffer_is_re_found_beside_its_box() -> None:
    motion = scenes.linear_motion((130, 240), (310, 240), (1.0, 1.0))
    frames, truth = make_frames(60, distractors=(), motion=motion)  # 3 px a frame: 90 px by frame 30
    assert iou(truth[0], truth[30]) < 0.2
    det = FakeDetector(truth, gate=threading.Event())
    out = _stale_click(frames, truth, det)
    first = next(s for s in out if s.box is not None)
    assert first.frame <= 31  # at once when the stale result is applied (frame 30): placed beside it
    assert iou(first.box, truth[first.frame]) > 0.6
    assert "acquire_search" not in {s.phase for s in out}  # no search: the re-find needs no models
    assert "detect" not in det.calls


def test_a_result_older_than_the_buffer_is_searched_for_when_the_target_left_its_place() -> None:
    motion = scenes.linear_motion((110, 240), (530, 240), (1.0, 1.0))
    frames, truth = make_frames(60, distractors=(), motion=motion)  # 7 px a frame: 1.8 widths by frame 30
    det = FakeDetector(truth, gate=threading.Event())
    out = _stale_click(frames, truth, det)
    assert all(s.box is None for s in out[:31])  # nothing beside the stale box: no tracker there
    assert out[30].phase == "acquire_search"  # it searched the current frames instead
    assert next(i for i, s in enumerate(out) if s.state == TrackStatus.TRACKING) < 45


def test_mark_lost_during_acquisition_makes_its_box_stale(moving) -> None:
    frames, truth = moving
    det = FakeDetector(truth, gate=threading.Event())
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([_click(truth[0])])  # a click waits for its acquisition
        out = [(session.update(f), 0.0) for f in frames[:10]]
        session.mark_lost("the video source reconnected")  # e.g. the stream broke after frame 9
        out += [(session.update(f), 0.0) for f in frames[10:30]]
        det.gate.set()
        assert session.wait_worker(30.0)
        out += feed(session, frames[30:])
    states = [s.state for s, _ in out]
    assert set(states[:31]) == {TrackStatus.ACQUIRING}
    assert out[30][0].phase == "acquire_search"  # the cat left its box's place: searched for
    assert states[-1] == TrackStatus.TRACKING
    _assert_on_target(out, truth)


@pytest.mark.parametrize("level", [RedetectLevel.AUTO, RedetectLevel.OPERATOR])
def test_a_wrong_lock_is_caught_by_the_first_check_right_after_adoption(moving, level: RedetectLevel) -> None:
    frames, truth = moving
    det = FakeDetector(truth, offset=(0.0, 150.0))  # the acquired box lies on grass below the cat
    with _session(det, level, tau_frames=1000) as session:  # no periodic check in this clip
        session.set_queries([_click(truth[0])])  # a click waits for its acquisition
        out = feed(session, frames[:40], every=1)
    states = [s.state for s, _ in out]
    first = states.index(TrackStatus.TRACKING)
    assert iou(out[first][0].box, truth[first]) == 0.0  # the wrong lock
    assert det.calls[:2] == ["encode", "describe"]  # the check came right after adoption
    if level == RedetectLevel.AUTO and states[first + 1] == TrackStatus.TRACKING:
        assert iou(out[first + 1][0].box, truth[first + 1]) > 0.5  # the check's detection re-centred it
        again = first + 1
    else:  # the failed first check searches again...
        assert states[first + 1] == TrackStatus.ACQUIRING
        assert out[first + 1][0].phase == "acquire_search"
        again = first + 1 + states[first + 1 :].index(TrackStatus.TRACKING)
    assert again < first + 6  # ...and finds the cat on a fresh frame
    assert all(iou(out[i][0].box, truth[i]) > 0.5 for i in range(again, 40))
    assert out[-1][0].redetections == 0
    assert TrackStatus.LOST not in states


def test_a_check_far_below_the_threshold_is_a_loss_at_once(moving) -> None:
    frames, truth = moving
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.OPERATOR, tau_frames=3, loss_checks=5) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames[:20], every=1)
        assert out[-1][0].state == TrackStatus.TRACKING
        det.blind = True  # from now on the tracked region looks like grass (similarity 0)
        calls = len(det.calls)
        out = feed(session, frames[20:40], every=1)
    states = [s.state for s, _ in out]
    assert TrackStatus.LOST in states
    assert det.calls[calls:].count("describe") == 1  # one check, not loss_checks of them


@pytest.mark.parametrize("level", list(RedetectLevel))
def test_mark_lost_drops_the_track_on_the_next_frame(moving, level: RedetectLevel) -> None:
    frames, truth = moving
    det = FakeDetector(truth)
    with _session(det, level) as session:
        session.set_queries([truth[0]])
        before = feed(session, frames[:20])
        assert before[-1][0].state == TrackStatus.TRACKING
        thread = threading.Thread(target=session.mark_lost, args=("the video source reconnected",))
        thread.start()
        thread.join()
        out = feed(session, frames[20:60])
    states = [s.state for s, _ in out]
    assert states[0] == TrackStatus.LOST
    assert out[0][0].box is None
    if level == RedetectLevel.OPERATOR:
        assert set(states) == {TrackStatus.LOST}
        return
    if level == RedetectLevel.AUTO:
        assert states[1] == TrackStatus.REDETECTING
    else:  # tracker: re-initialised from the last good box, never a detection
        assert "detect" not in det.calls
    assert states[-1] == TrackStatus.TRACKING
    assert out[-1][0].redetections == 1
    assert iou(out[-1][0].box, truth[59]) > 0.5


def test_track_state_json_carries_the_error() -> None:
    frames, truth = make_frames(12, motion=scenes.ellipse_motion(rx=40, ry=20))
    det = FakeDetector(truth, fail="encode")
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames, every=1)
    record = out[-1][0].to_json()
    assert record["state"] == "idle"
    assert "fake encode failure" in record["error"]


# ---- real models ----------------------------------------------------------------------------------------


def feed_lockstep(session: TrackSession, frames: list[Frame], every: int) -> list[TrackState]:
    """Feed frames, letting the worker finish its job every `every` frames.

    This fixes the worker's speed in frames (as on a machine where a model job takes `every` frames)
    whatever this machine's load, so the test checks behaviour, not this CPU's speed.
    """
    return [state for state, _ in feed(session, frames, every)]


@pytest.mark.slow
@pytest.mark.models
def test_auto_reacquires_the_right_object_with_real_models(segmenter, describer) -> None:
    from server.pipeline.detect import Detector

    # A 1 s occlusion; the cup scores 0.55-0.86 against the cat with these models: a real look-alike.
    names = ("cup", "cat_grey", "astronaut")
    seq = list(
        scenes.sequence(
            90,
            distractors=names,
            occlusion=(25, 55),
            motion=scenes.ellipse_motion(rx=60, ry=30),
            with_distractors=True,
        )
    )
    frames = [Frame(image, i, i / 30.0) for i, (image, _, _) in enumerate(seq)]
    truth = [t for _, t, _ in seq]
    detector = Detector(segmenter, describer)
    with TrackSession(detector, redetect=RedetectLevel.AUTO, tau_frames=5, loss_checks=2) as session:
        session.set_queries([Click(*truth[0].center)])
        out = feed_lockstep(session, frames, every=5)
    states = [s.state for s in out]
    assert states[5] == TrackStatus.TRACKING
    assert TrackStatus.REDETECTING in states[25:60]
    back = [i for i in range(55, 90) if states[i] == TrackStatus.TRACKING]
    assert back, states[55:]
    assert back[0] < 82  # how many jobs fit in a lockstep window depends on this machine's load
    assert all(iou(out[i].box, truth[i]) > 0.5 for i in range(back[0] + 3, 90))
    assert out[-1].redetections >= 1
    for s, (_, _, distractors) in zip(out, seq, strict=True):  # never a false lock on a distractor
        if s.state == TrackStatus.TRACKING:
            assert max(iou(s.box, d) for d in distractors) < 0.2, s


class _TemplateFake(FakeDetector):
    """A template query: its descriptor is the target's; detection finds the target's region."""

    def encode(self, frame: Frame, query) -> QueryEncoding:
        if isinstance(query, Template):
            self._enter("encode")
            return QueryEncoding(TARGET, None, None, 1.0, TARGET[None, :])
        return super().encode(frame, query)


@pytest.mark.parametrize("hidden", [False, True])
def test_a_template_is_acquired_only_where_it_stands_out_of_its_frame(hidden: bool) -> None:
    frames, truth = make_frames(30, motion=scenes.ellipse_motion(rx=40, ry=20))
    if hidden:  # the template's object is not in view: detection still offers its best region
        truth = dict.fromkeys(truth, None)
    det = _TemplateFake(truth)
    det.detect = lambda frame, d: [  # type: ignore[method-assign]
        Detection(b, det._mask(frame, b), 0.9, 0, None) for b in [truth[frame.index] or Box(10, 10, 90, 90)]
    ]
    _template_run(det, frames, truth, hidden)


def test_a_templates_best_region_that_only_resembles_itself_is_no_target() -> None:
    """The object is not in view; detection offers a patch unlike the picture and unlike the rest of the
    frame (its own descriptor). Scored with its own descriptor in the query it would stand out of its
    frame (a grass patch at 0.59 so held the lock of a turtle template run); scored by the picture, it
    does not, and the memory never takes its descriptor."""
    frames, _ = make_frames(30, motion=scenes.ellipse_motion(rx=40, ry=20))
    hidden = dict.fromkeys(range(30))
    patch, own = Box(10, 10, 90, 90), np.eye(384, dtype=np.float32)[2]
    det = _TemplateFake(hidden)
    det.detect = lambda frame, d: [Detection(patch, det._mask(frame, patch), 0.59, 0, None)]  # type: ignore[method-assign]
    det._seen = lambda frame, box, mine: own if iou(box, patch) > 0.5 else OTHER  # type: ignore[method-assign]
    det.describe_region = lambda frame, box: QueryEncoding(own, det._mask(frame, box), box, 0.9)  # type: ignore[method-assign]
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(np.full((100, 100, 3), 128, np.uint8))])
        out = feed(session, frames, every=1)
        assert float(session.memory.query() @ own) < 0.5  # the picture alone, not the patch
    assert TrackStatus.TRACKING not in [s.state for s, _ in out]
    assert out[-1][0].phase == "acquire_search"


def test_a_template_whose_object_comes_into_view_later_is_searched_for() -> None:
    frames, truth = make_frames(30, motion=scenes.ellipse_motion(rx=40, ry=20))
    seen = {i: (b if i >= 12 else None) for i, b in truth.items()}  # the drone reaches it at frame 12
    _template_run(_TemplateFake(seen), frames, seen, hidden=False)


def _template_run(det: FakeDetector, frames: list[Frame], truth: dict, hidden: bool) -> None:
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(np.full((100, 100, 3), 128, np.uint8))])  # no keypoints: DINO decides
        out = feed(session, frames, every=1)
    states = [s.state for s, _ in out]
    if hidden:  # the region scores like its surround: never a box
        assert TrackStatus.TRACKING not in states
        assert out[-1][0].phase == "acquire_search"
    else:
        assert states[-1] == TrackStatus.TRACKING
        assert iou(out[-1][0].box, truth[29]) > 0.5
        assert out[-1][0].score > 0.9


def test_a_textured_template_is_placed_by_its_keypoints_when_dino_sees_nothing() -> None:
    frames, truth = make_frames(20, distractors=(), motion=scenes.ellipse_motion(rx=40, ry=20))
    t = truth[10]
    picture = frames[10].image[int(t.y0) : int(t.y1), int(t.x0) : int(t.x1)].copy()  # a photo of the cat
    det = _TemplateFake(truth)
    det.detect = lambda frame, d: []  # type: ignore[method-assign]
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(picture)])
        out = feed(session, frames, every=1)
    assert out[-1][0].state == TrackStatus.TRACKING
    assert iou(out[-1][0].box, truth[19]) > 0.5


def test_vision_settings_apply_to_a_running_session_or_are_refused() -> None:
    from server.settings import load_settings

    _, truth = make_frames(2)
    with _session(FakeDetector(truth), RedetectLevel.AUTO, memory_size=32) as session:
        assert session.live_settings()["tracker_stabilise"] is True
        change = {
            "tau_frames": 30,
            "redetect": "operator",
            "loss_confidence": 0.4,
            "tracker_stabilise": False,
        }
        session.apply_vision(load_settings(None, vision=change).vision)
        live = session.live_settings()
        assert (live["tau_frames"], live["redetect"], live["loss_confidence"]) == (30, "operator", 0.4)
        assert live["tracker_stabilise"] is False
        assert session._new_tracker()._ego is None  # the next tracker start runs without it
        assert session.memory.tau_frames == 30
        assert session.level == RedetectLevel.OPERATOR
        with pytest.raises(ValueError, match="memory_size cannot change"):
            session.apply_vision(load_settings(None, vision={"memory_size": 8, "tau_frames": 5}).vision)
        assert session.live_settings()["tau_frames"] == 30  # nothing changed


def test_a_box_dropped_before_its_descriptors_came_is_still_acquired(moving) -> None:
    frames, truth = moving
    det = FakeDetector(truth, gate=threading.Event())
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = [(session.update(f), 0.0) for f in frames[:10]]
        assert out[-1][0].phase == "confirming"
        session.mark_lost("the video source reconnected")
        out += [(session.update(f), 0.0) for f in frames[10:20]]
        assert out[-1][0].phase == "acquiring"  # the acquisition is still in flight, not thrown away
        det.gate.set()
        assert session.wait_worker(30.0)
        out += feed(session, frames[20:])
    assert out[-1][0].state == TrackStatus.TRACKING
    assert iou(out[-1][0].box, truth[89]) > 0.5
    assert TrackStatus.LOST not in [s.state for s, _ in out]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_any_sequence_of_operator_actions_and_faults_stays_inside_the_state_table(
    seed: int, caplog: pytest.LogCaptureFixture
) -> None:
    frames, truth = make_frames(120, occlusion=(50, 70), motion=scenes.ellipse_motion(rx=80, ry=40))
    rng = np.random.default_rng(seed)
    det = FakeDetector(truth)
    level = [RedetectLevel.AUTO, RedetectLevel.OPERATOR, RedetectLevel.TRACKER][seed % 3]
    with caplog.at_level("INFO", logger="server.pipeline.session"), _session(det, level) as session:
        for k, frame in enumerate(frames):
            act = rng.random()
            t = truth[frame.index]
            if act < 0.04 and t is not None:
                session.set_queries([t if rng.random() < 0.5 else _click(t)])
            elif act < 0.06:
                session.mark_lost("a fault")
            elif act < 0.07:
                session.clear()
            elif act < 0.1:
                det.blind = not det.blind
            session.update(frame)
            if k % int(rng.integers(1, 4)) == 0:
                assert session.wait_worker(30.0)
    assert not [r for r in caplog.records if "not a transition" in r.getMessage()]
    assert any("->" in r.getMessage() for r in caplog.records)  # it did go through the machine


def test_a_clear_cancels_a_running_acquisition_at_its_next_stage() -> None:
    frames, truth = make_frames(10, motion=scenes.ellipse_motion(rx=40, ry=20))
    det = FakeDetector(truth, gate=threading.Event())  # encode blocks: a huge picture being encoded
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([_click(truth[0]), _click(truth[0])])
        session.update(frames[0])
        time.sleep(0.2)  # the worker is inside the first encode
        session.clear()
        det.gate.set()
        assert session.wait_worker(10.0)
        assert det.calls == ["encode"]  # the second query was never encoded, nothing described
        out = feed(session, frames[1:])
    assert all(s.state == TrackStatus.IDLE for s, _ in out)


@pytest.mark.parametrize("given", ["box", "click"])
def test_a_query_given_on_an_older_frame_is_applied_there_and_tracked_forward(moving, given: str) -> None:
    frames, truth = moving  # the cat has moved off its frame-0 box by frame 30
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        out = [(session.update(f), 0.0) for f in frames[:30]]
        session.set_queries([truth[0] if given == "box" else _click(truth[0])], frame_index=0)
        out += feed(session, frames[30:], every=1)
    tracked = [(s, i) for i, (s, _) in enumerate(out) if s.state == TrackStatus.TRACKING]
    assert tracked
    assert all(iou(s.box, truth[s.frame]) > 0.5 for s, _ in tracked)  # never the stale frame-0 box
    assert det.encoded_on == 0  # the models looked at the frame the operator saw
    assert out[-1][0].state == TrackStatus.TRACKING


def test_a_box_drawn_on_an_older_frame_is_tracked_at_once_not_after_the_models(moving) -> None:
    """The page sends the frame the operator drew on, a second behind: the box is carried through the
    buffered frames on the spot, so the very next state is on the target while the acquisition still runs."""
    frames, truth = moving
    gate = threading.Event()  # the models take as long as this test likes
    det = FakeDetector(truth, gate=gate)
    with _session(det, RedetectLevel.AUTO) as session:
        for f in frames[:30]:
            session.update(f)
        session.set_queries([truth[0]], frame_index=0)
        first = session.update(frames[30])
        assert first.state == TrackStatus.TRACKING
        assert first.phase == "confirming"
        assert iou(first.box, truth[30]) > 0.5  # carried to now, not the stale frame-0 box
        gate.set()
        out = feed(session, frames[31:], every=1)
    assert out[-1][0].state == TrackStatus.TRACKING
    assert iou(out[-1][0].box, truth[frames[-1].index]) > 0.5


def _tracked_to_41(session: TrackSession, frames: list[Frame], truth: dict[int, Box | None]) -> None:
    """A box query on frame 0 of `moving`, tracking at frame 40, every finished check applied by frame 41."""
    session.set_queries([truth[0]])
    feed(session, frames[:40], every=1)
    assert session.update(frames[40]).phase == "tracking"
    assert session.wait_worker(30.0)
    session.update(frames[41])  # any finished check applied


def _tracker_on(frame: Frame, box: Box) -> BoxTracker:
    """A CSRT tracker started at `box` on `frame`: a job's caught-up tracker, as a test hands it over."""
    tracker = BoxTracker("csrt")
    tracker.init(frame.image, box)
    return tracker


@pytest.mark.parametrize("caught_up", [True, False], ids=["not-adoptable", "catch-up-failed"])
def test_a_re_centring_that_cannot_be_adopted_is_judged_on_the_tracked_boxs_own_score(
    moving, caught_up: bool
) -> None:
    """A check found the target elsewhere (0.95) while the tracked box scored 0.10, and the move could not
    be carried to now (the stream broke since, or the catch-up itself failed: no tracker): the check is the
    tracked box's, and it fails; it passed on the detection elsewhere before (a grass box at 0.18 kept a
    turtle template run's lock on 0.82)."""
    from server.pipeline.worker import Result

    frames, truth = moving
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        _tracked_to_41(session, frames, truth)
        elsewhere = truth[35]
        helper = _tracker_on(frames[35], elsewhere)
        session._frames.mark_break(38)  # frames after 35 no longer continue it: the move cannot be adopted
        check = Result("check", session._generation, 35, 0.0, box=elsewhere, score=0.95, box_score=0.10)
        check.descriptor, check.tracker, check.tracked_to = OTHER, helper if caught_up else None, 35
        check.gap = not caught_up
        session._worker.results.append(check)
        state = session.update(frames[42])
    assert state.phase != "tracking" or session._fails >= 1, state


def test_a_check_never_re_centres_on_what_a_search_would_refuse() -> None:
    """A template target's first check (no verified view, no anchor yet): the tracked box reads unlike
    the target and the detection elsewhere is a mask over most of the frame at 0.95. A search refuses such
    a candidate (size); a check's re-centring did not, and moved the tracker onto the background (turtle
    template runs: re-centred in `confirming` onto grass at 0.57-0.63, three times in a run)."""
    frames, truth = make_frames(40, motion=scenes.ellipse_motion(rx=40, ry=20))
    background = Box(0, 0, 600, 460)
    det = _TemplateFake(truth)
    answers = iter([truth[0]])  # the acquisition finds the object; every later detection is the background

    def detect(frame: Frame, d: np.ndarray) -> list[Detection]:
        box = next(answers, None)
        if box is not None:
            det.encoded_on = frame.index  # the acquisition's frame sees the object; no later frame does
            return [Detection(box, det._mask(frame, box), 0.95, 0, None)]
        return [Detection(background, det._mask(frame, background), 0.95, 0, None)]

    det.detect, det.blind = detect, True  # type: ignore[method-assign]
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(np.full((100, 100, 3), 128, np.uint8))])
        out = feed(session, frames, every=1)
    assert any(s.phase == "confirming" for s, _ in out)
    boxes = [s.box for s, _ in out if s.box is not None]
    assert boxes
    assert all(iou(b, background) < 0.5 for b in boxes)


def test_a_template_region_that_fails_its_first_check_is_not_remembered_as_a_look_alike() -> None:
    """The picture's object is found, but its first check reads the box unlike the target (a real run:
    the tracker's box held the cup's right half, a ring negative the rest of it). It may be the target
    itself: every later search found the cup and refused it as "a known look-alike" for 90 s. Refused once,
    the same object is adopted again by the next search and verified."""
    frames, truth = make_frames(40, motion=scenes.ellipse_motion(rx=40, ry=20))
    det = _TemplateFake(truth)
    misread: list[int] = []
    seen = det._seen

    def first_check_misreads(frame: Frame, box: Box, own: bool) -> np.ndarray:
        on_target = iou(box, truth.get(frame.index)) > 0.3
        if frame.index > 0 and on_target and not misread:  # after frame 0's acquisition: the first check
            misread.append(frame.index)
        if misread and frame.index == misread[0]:  # on that check's frame the box reads like background
            return OTHER
        return seen(frame, box, own)

    det._seen = first_check_misreads  # type: ignore[method-assign]
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(np.full((100, 100, 3), 128, np.uint8))])
        out = feed(session, frames, every=1)
        assert session.scores.snapshot().distractors.shape[0] == 0  # the target is no look-alike
    phases = [s.phase for s, _ in out]
    assert misread
    assert "acquire_search" in phases[phases.index("confirming") :]  # the first check failed...
    assert out[-1][0].state == TrackStatus.TRACKING  # ...and the same object was found and verified
    assert iou(out[-1][0].box, truth[39]) > 0.5


def test_a_template_region_refused_at_its_first_check_leaves_no_size_for_the_search() -> None:
    """A picture's best DINO region is a large patch (the target hidden), adopted, and its first check
    reads it unlike the target. Its size is no reference for the search: when the much smaller target comes
    into view, the search takes it (a tar-sim run refused a turtle's keypoint placements for 50 s for
    their size against such a patch's)."""
    frames, truth = make_frames(50, distractors=(), motion=scenes.ellipse_motion(rx=40, ry=20))
    seen = {i: (b if i >= 20 else None) for i, b in truth.items()}
    patch = Box(10, 10, 330, 260)
    assert patch.area > 4 * max(b.area for b in truth.values() if b is not None)
    det = _TemplateFake(seen)
    plain_seen = det._seen

    def patch_reads_as_target_at_first(frame: Frame, box: Box, own: bool) -> np.ndarray:
        if iou(box, patch) > 0.5:
            return TARGET if frame.index == 0 else OTHER  # the acquisition frame only
        return plain_seen(frame, box, own)

    def offers(frame: Frame, d: np.ndarray) -> list[Detection]:
        if frame.index == 0:
            return [Detection(patch, det._mask(frame, patch), 0.9, 0, None)]
        t = seen.get(frame.index)
        return [Detection(t, det._mask(frame, t), 0.9, 0, None)] if t is not None else []

    det._seen = patch_reads_as_target_at_first  # type: ignore[method-assign]
    det.detect = offers  # type: ignore[method-assign]
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([Template(np.full((100, 100, 3), 128, np.uint8))])
        out = feed(session, frames, every=1)
    phases = [s.phase for s, _ in out]
    assert "confirming" in phases[:20]  # the patch was taken...
    assert "acquire_search" in phases[phases.index("confirming") : 20]  # ...and refused at its first check
    assert out[-1][0].state == TrackStatus.TRACKING
    assert iou(out[-1][0].box, truth[49]) > 0.5


class _GrassFake(FakeDetector):
    """While the target is hidden, a patch of ground scores `grass` against the target's memory, far above
    the rest of its frame (0): it stands out of that frame, yet is far less like the operator's box (1.0)."""

    grass_box: Box = Box(450, 340, 570, 440)  # the size of the target, away from its path
    grass: float = 0.37

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box) -> float:
        if self.truth.get(frame.index) is None and iou(box, self.grass_box) > 0.5:
            return self.grass
        return super().match_in_box(frame, descriptor, box)

    def describe_box(self, frame: Frame, box: Box) -> np.ndarray:
        if self.truth.get(frame.index) is None and iou(box, self.grass_box) > 0.5:
            return np.eye(384, dtype=np.float32)[2]  # unlike the look-alike the hidden lock was (OTHER)
        return super().describe_box(frame, box)

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list[Detection]:
        if self.truth.get(frame.index) is None:
            self._enter("detect")
            return [Detection(self.grass_box, self._mask(frame, self.grass_box), self.grass, 0, None)]
        return super().detect(frame, descriptors)


def test_before_any_verified_view_a_search_never_adopts_ground_far_less_like_the_operators_box() -> None:
    """The operator's box is tracked, the target hides before its first check, and a search runs with no
    verified view of it. A patch of ground that stands out of its own frame (0.37 against 0) is still far
    less like the operator's region (1.0) than like the background: refused. The target is found again when
    it comes back."""
    frames, truth = make_frames(
        90, occlusion=(1, 45), distractors=(), motion=scenes.ellipse_motion(rx=40, ry=20)
    )
    det = _GrassFake(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        session.set_queries([truth[0]])
        out = feed(session, frames, every=1)
    assert "detect" in det.calls  # the full searches ran while it was hidden, and saw the ground
    hidden = [s for s, _ in out[3:45]]
    assert TrackStatus.REDETECTING in [s.state for s in hidden]
    assert all(s.box is None or iou(s.box, _GrassFake.grass_box) < 0.5 for s in hidden)
    assert out[-1][0].state == TrackStatus.TRACKING
    assert iou(out[-1][0].box, truth[89]) > 0.5


def test_a_refit_check_restarts_the_tracker_at_its_box_and_counts_as_passed(moving) -> None:
    """A check that refitted the tracked box to its object's mask (TrackPolicy.refit_box): the session
    takes the caught-up tracker at the refitted box and judges the check on the tracked box's own score, so
    a refit is a passed check (a positive, no failure), not a move to be verified by the next check."""
    from server.pipeline.worker import Result

    frames, truth = moving
    det = FakeDetector(truth)
    with _session(det, RedetectLevel.AUTO) as session:
        _tracked_to_41(session, frames, truth)
        positives = session.scores.n_positives
        fit = truth[41]
        helper = _tracker_on(frames[41], fit)
        check = Result("check", session._generation, 41, 0.0, box=fit, score=0.97, box_score=0.97)
        check.descriptor, check.tracker, check.tracked_to, check.refit = TARGET, helper, 41, True
        session._worker.results.append(check)
        state = session.update(frames[42])
        assert session._tracker is helper
    assert state.phase == "tracking"
    assert session._fails == 0
    assert session.scores.n_positives >= positives + 1
    assert state.box is not None
    assert iou(state.box, truth[42]) > 0.7
