"""Text queries without torch: the region rule (text_query.encode_text), the refusals without CLIP, and a
text query through TrackSession's state machine with a fake detector."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass

import numpy as np
import pytest

from server.pipeline.encodings import QueryEncoding
from server.pipeline.errors import UnsupportedQueryError
from server.pipeline.session import TrackSession
from server.pipeline.text_query import TextNotFoundError, encode_text
from server.pipeline.types import Box, Frame, Mask, RedetectLevel, Text, TrackStatus
from tests.pipeline.test_cli_detect import _run
from tests.pipeline.test_session import TARGET, FakeDetector, make_frames


def _region(x0: int, y0: int, x1: int, y1: int) -> Mask:
    m = np.zeros((120, 160), bool)
    m[y0:y1, x0:x1] = True
    return Mask(m, 0.9)


@dataclass
class _Scores:
    probabilities: np.ndarray
    best: int | None


class _Scorer:
    """CLIP's answer given by the test: `probs` per crop, in the order of the regions."""

    accept = 0.5

    def __init__(self, probs: list[float]) -> None:
        self.probs = np.asarray(probs, np.float32)
        self.crops: list[tuple[int, ...]] = []

    def score(self, text: str, crops: list[np.ndarray]) -> _Scores:
        self.crops = [c.shape for c in crops]
        best = int(np.argmax(self.probs))
        return _Scores(self.probs, best if self.probs[best] >= self.accept else None)


def _frame() -> Frame:
    return Frame(np.full((120, 160, 3), 90, np.uint8), 7, 0.0)


def test_the_most_probable_region_is_the_answer_with_its_probability_as_score() -> None:
    regions = [_region(0, 0, 20, 20), _region(40, 30, 100, 90), _region(110, 10, 150, 50)]
    scorer = _Scorer([0.2, 0.7, 0.6])
    pooled: list[int] = []

    def pool(mask: np.ndarray) -> np.ndarray:
        pooled.append(int(mask.sum()))
        return TARGET

    enc = encode_text(_frame(), Text("a grey box"), regions, scorer, pool)
    assert enc.box == Box(40, 30, 100, 90)
    assert enc.score == pytest.approx(0.7)
    assert pooled == [60 * 60]  # the answer's own mask, pooled once
    # each crop is its region's box grown by 10 % on each side (clipped to the frame)
    assert scorer.crops == [(22, 22, 3), (72, 72, 3), (48, 48, 3)]


def test_no_region_reaching_the_probability_is_no_answer() -> None:
    regions = [_region(0, 0, 20, 20), _region(40, 30, 100, 90)]
    with pytest.raises(TextNotFoundError, match=r"looks like 'a cat'.*0\.40 < 0\.50") as err:
        encode_text(_frame(), Text("a cat"), regions, _Scorer([0.1, 0.4]), lambda m: TARGET)
    assert err.value.probability == pytest.approx(0.4)


def test_a_detector_without_clip_refuses_text_naming_the_setting() -> None:
    from server.pipeline.detect import Detector

    det = Detector(None, None)
    with pytest.raises(UnsupportedQueryError, match=r"models\.clip_dir"):
        det.encode(_frame(), Text("a red car"))


def test_detect_text_without_clip_is_one_line_naming_the_setting(tmp_path, monkeypatch) -> None:
    import cv2

    image = tmp_path / "scene.png"
    cv2.imwrite(str(image), np.zeros((60, 80, 3), np.uint8))
    monkeypatch.delenv("TAR_GCS_MODELS__CLIP_DIR", raising=False)  # the default settings: no CLIP
    done: subprocess.CompletedProcess = _run(str(image), "--text", "a red car")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "text queries need a CLIP checkpoint: set models.clip_dir" in lines[0]
    assert done.stdout == ""


@dataclass
class _TextDetector(FakeDetector):
    """Finds a text query where the target truly is, with CLIP's probability `probability`."""

    probability: float = 0.8

    def encode(self, frame: Frame, query, *, between=None) -> QueryEncoding:
        if not isinstance(query, Text):
            return super().encode(frame, query)
        self._enter("encode")
        self.encoded_on = frame.index
        box = self.truth[frame.index]
        assert box is not None
        return QueryEncoding(TARGET, self._mask(frame, box), box, self.probability)


def test_a_text_query_is_tracked_like_a_found_object() -> None:
    frames, truth = make_frames(40)
    det = _TextDetector(truth)
    with TrackSession(det, redetect=RedetectLevel.AUTO, tau_frames=5, loss_checks=2) as session:
        session.set_queries([Text("the target")])
        states = []
        for k, frame in enumerate(frames):
            states.append(session.update(frame))
            if k % 3 == 0:
                assert session.wait_worker(60.0)
    assert states[0].state == TrackStatus.ACQUIRING
    tracked = [s for s in states if s.state == TrackStatus.TRACKING and s.box is not None]
    assert len(tracked) >= 30
    assert session._lock_evidence == "text"  # CLIP's region: no operator anchor is kept for it


@dataclass
class _NowhereDetector(FakeDetector):
    """CLIP finds no region for any text; other queries as FakeDetector."""

    def encode(self, frame: Frame, query, *, between=None) -> QueryEncoding:
        if isinstance(query, Text):
            self._enter("encode")
            raise TextNotFoundError(f"no region of frame {frame.index} looks like {query.text!r}", 0.2)
        return super().encode(frame, query)


def _run_session(det: FakeDetector, queries: list, frames: list[Frame]) -> list:
    with TrackSession(det, redetect=RedetectLevel.AUTO, tau_frames=5, loss_checks=2) as session:
        session.set_queries(queries)
        states = []
        for k, frame in enumerate(frames):
            states.append(session.update(frame))
            if k % 3 == 0:
                assert session.wait_worker(60.0)
    return states


def test_a_text_that_names_nothing_beside_a_click_leaves_the_click_to_acquire() -> None:
    from tests.pipeline.test_session import _click

    frames, truth = make_frames(30)
    states = _run_session(_NowhereDetector(truth), [Text("a unicorn"), _click(truth[0])], frames)
    assert states[-1].state == TrackStatus.TRACKING
    assert states[-1].error is None
    assert sum(s.box is not None for s in states) >= 20


def test_a_text_alone_that_names_nothing_ends_the_acquisition_saying_so() -> None:
    frames, truth = make_frames(15)
    states = _run_session(_NowhereDetector(truth), [Text("a unicorn")], frames)
    assert states[-1].state == TrackStatus.IDLE
    assert "looks like 'a unicorn'" in (states[-1].error or "")
    assert all(s.box is None for s in states)


class _Stages:
    """A Detector's models for a text query, recording the order they ran in: SAM's embedding and grid
    (`sam`), DINO's feature pass (`dino`); CLIP (`clip`) is the _Scorer wrapped by `_ClipLog`."""

    def __init__(self, log: list[str]) -> None:
        self.log = log

    def embed(self, image: np.ndarray) -> object:
        self.log.append("sam")
        return object()

    def everything(self, embedding: object) -> list[Mask]:
        return [_region(0, 0, 20, 20), _region(40, 30, 100, 90)]

    def features(self, image: np.ndarray) -> object:
        self.log.append("dino")
        return self

    def pool(self, mask: np.ndarray) -> np.ndarray:
        return TARGET


class _ClipLog(_Scorer):
    def __init__(self, probs: list[float], log: list[str]) -> None:
        super().__init__(probs)
        self.log = log

    def score(self, text: str, crops: list[np.ndarray]) -> _Scores:
        self.log.append("clip")
        return super().score(text, crops)


@pytest.mark.parametrize("cancel_after", ["sam", "clip"])
def test_a_cancelled_text_acquisition_stops_at_the_next_stage(cancel_after: str) -> None:
    """A new query (or a clear) cancels the job: a text acquisition stops after SAM's grid, before CLIP,
    or after CLIP, before DINO's pass, not only once the whole encoding is done."""
    from server.pipeline.detect import Detector
    from server.pipeline.jobs import run_job
    from server.pipeline.worker import Job

    log: list[str] = []
    job = Job("acquire", 1, _frame(), queries=[Text("a grey box")])

    class _Cancelling(list):  # the cancel arrives while the stage named `cancel_after` runs
        def append(self, stage: str) -> None:
            super().append(stage)
            if stage == cancel_after:
                job.cancelled.set()

    log = _Cancelling()
    stages = _Stages(log)
    det = Detector(stages, stages, texter=_ClipLog([0.2, 0.9], log))
    result = run_job(job, det)
    assert result.box is None  # a cancelled job's empty result
    assert result.descriptor is None
    assert list(log) == (["sam"] if cancel_after == "sam" else ["sam", "clip"])


def test_an_uncancelled_text_acquisition_runs_sam_then_clip_then_dino() -> None:
    from server.pipeline.detect import Detector

    log: list[str] = []
    stages = _Stages(log)
    det = Detector(stages, stages, texter=_ClipLog([0.2, 0.9], log))
    ticks: list[int] = []
    enc = det.encode(_frame(), Text("a grey box"), between=lambda: ticks.append(len(log)))
    assert enc.box == Box(40, 30, 100, 90)
    assert log == ["sam", "clip", "dino"]  # DINO only for the answer, after CLIP found one
    assert ticks == [1, 2]  # once after SAM, once after CLIP
