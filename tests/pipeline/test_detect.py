"""Detector tests: pure helpers and the detector's logic on fakes, then the real models on real photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from server.pipeline import proposals as prop
from server.pipeline.detect import Detector
from server.pipeline.errors import QueryError, UnsupportedQueryError
from server.pipeline.track import iou
from server.pipeline.types import Box, Click, Frame, Mask, Template, Text
from server.settings import VisionSettings

# ---- pure helpers -----------------------------------------------------------------------------------


def _bumps(shape: tuple[int, int], centres: list[tuple[int, int, float]]) -> np.ndarray:
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    sim = np.zeros(shape, np.float32)
    for r, c, a in centres:
        sim = np.maximum(sim, a * np.exp(-((yy - r) ** 2 + (xx - c) ** 2) / 4.0))
    return sim


def test_find_peaks_orders_by_value_and_respects_floor_and_k() -> None:
    sim = _bumps((24, 32), [(5, 6, 0.9), (18, 25, 0.7), (12, 15, 0.2)])
    peaks = prop.find_peaks(sim, k=8, floor=0.3)
    assert [(p.row, p.col) for p in peaks] == [(5, 6), (18, 25)]
    assert peaks[0].value == pytest.approx(0.9, abs=1e-6)
    assert len(prop.find_peaks(sim, k=1, floor=0.0)) == 1
    assert prop.find_peaks(sim, k=8, floor=0.95) == []


def test_find_peaks_plateau_gives_one_peak() -> None:
    sim = np.zeros((10, 10), np.float32)
    sim[4:6, 4:6] = 0.8
    peaks = prop.find_peaks(sim, k=8, floor=0.5)
    assert len(peaks) == 1
    assert 4 <= peaks[0].row <= 5
    assert 4 <= peaks[0].col <= 5


def test_grid_to_pixels_maps_cell_centres() -> None:
    xy = prop.grid_to_pixels([prop.Peak(0, 0, 1.0), prop.Peak(23, 31, 1.0)], (24, 32), (640, 480))
    np.testing.assert_allclose(xy, [[10.0, 10.0], [630.0, 470.0]])


def test_blob_box_spans_the_connected_cells_above_the_relative_level() -> None:
    sim = np.zeros((24, 32), np.float32)
    sim[4:8, 2:6] = 0.9  # the object, 4x4 cells
    sim[4:8, 6] = 0.5  # a weaker fringe: below 0.7 * 0.9
    sim[20, 30] = 0.95  # another blob, not connected
    box = prop.blob_box(sim, prop.Peak(5, 3, 0.9), 0.7, (640, 480))
    assert box == pytest.approx((40.0, 80.0, 120.0, 160.0))


def _rect(x0: int, y0: int, x1: int, y1: int, shape: tuple[int, int] = (40, 40)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_overlap_and_dedupe() -> None:
    big, part, far, dup = _rect(0, 0, 20, 20), _rect(0, 0, 8, 8), _rect(28, 28, 40, 40), _rect(0, 0, 20, 19)
    iou, cont = prop.overlap_matrices([big, part, far, dup], step=1)
    assert iou[0, 2] == 0.0
    assert cont[0, 1] == pytest.approx(1.0)
    assert iou[0, 1] == pytest.approx(64 / 400)
    assert iou[0, 3] == pytest.approx(380 / 400)
    kept = prop.dedupe(np.array([0.9, 0.8, 0.7, 0.95]), iou, max_iou=0.7)
    assert kept == [3, 1, 2]  # the duplicate with the better score wins over `big`


def test_assign_takes_most_similar_query_and_skips_same_object_runner_up() -> None:
    e = np.eye(3, dtype=np.float32)
    regions = prop.unit_rows(np.stack([e[0] + 0.1 * e[1], e[1], e[0] + 0.3 * e[2]]))
    queries = np.stack([e[0], e[1]])
    same = np.zeros((3, 3), bool)
    scored = prop.assign(regions, queries, same)
    by_region = {s.region: s for s in scored}
    assert by_region[0].query == 0
    assert by_region[1].query == 1
    assert by_region[2].query == 0
    assert by_region[0].runner_up == pytest.approx(float(regions[2, 0]))
    same[0, 2] = same[2, 0] = True  # region 2 is a part of region 0: not a rival
    by_region = {s.region: s for s in prop.assign(regions, queries, same)}
    assert by_region[0].runner_up == pytest.approx(float(regions[1, 0]))
    assert [s.score for s in scored] == sorted((s.score for s in scored), reverse=True)


@pytest.mark.parametrize(
    ("score", "runner_up", "ok"),
    [(0.8, None, True), (0.8, 0.7, True), (0.8, 0.79, False), (0.55, None, False), (0.6, 0.58, True)],
)
def test_accepted_threshold_and_margin(score: float, runner_up: float | None, ok: bool) -> None:
    assert prop.accepted(score, runner_up, threshold=0.6, margin=0.02) is ok


def test_unit_rows_rejects_bad_shapes() -> None:
    np.testing.assert_allclose(np.linalg.norm(prop.unit_rows(np.ones(4)), axis=1), [1.0])
    with pytest.raises(ValueError, match="rows"):
        prop.unit_rows(np.ones((2, 5)), dim=4)
    with pytest.raises(ValueError, match="non-zero"):
        prop.unit_rows(np.zeros((1, 4)))


# ---- fakes: colour blobs stand in for objects, colour for DINO features -----------------------------

BG = (128, 128, 128)


def _colour_desc(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 -> (..., 4) unit descriptors; grey background maps near a fixed direction."""
    c = rgb.astype(np.float32) / 255.0
    d = np.concatenate([c - 0.5, np.full((*c.shape[:-1], 1), 0.05, np.float32)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


class FakeFeatures:
    def __init__(self, image: np.ndarray, cell: int = 8) -> None:
        self.pix = _colour_desc(image)
        h, w = image.shape[0] // cell, image.shape[1] // cell
        grid = cv2.resize(self.pix, (w, h), interpolation=cv2.INTER_AREA)
        self.grid = grid / np.linalg.norm(grid, axis=-1, keepdims=True)

    def pool(self, mask: np.ndarray) -> np.ndarray:
        v = self.pix[mask].mean(axis=0)
        return (v / np.linalg.norm(v)).astype(np.float32)

    def similarity(self, d: np.ndarray) -> np.ndarray:
        return self.grid @ d


class FakeDescriber:
    def __init__(self) -> None:
        self.calls = 0

    def features(self, image: np.ndarray, input_hw: tuple[int, int] | None = None) -> FakeFeatures:
        self.calls += 1
        return FakeFeatures(image)


class FakeSegmenter:
    """Masks are connected regions of one colour; the embedding is the image itself."""

    def __init__(self) -> None:
        self.embeds = 0

    def embed(self, image: np.ndarray) -> np.ndarray:
        self.embeds += 1
        return image

    def point(self, emb: np.ndarray, x: float, y: float) -> Mask:
        same = np.all(emb == emb[int(y), int(x)], axis=-1).astype(np.uint8)
        _, labels = cv2.connectedComponents(same)
        return Mask(labels == labels[int(y), int(x)], 0.95)

    def box(self, emb: np.ndarray, box: Box) -> Mask:
        x, y = box.center
        return self.point(emb, x, y)

    def predict(self, emb: np.ndarray, points=None, labels=None, box: Box | None = None) -> Mask:
        return self.point(emb, *points[0]) if points is not None else self.box(emb, box)

    def everything(self, emb: np.ndarray) -> list[Mask]:
        fg = np.any(emb != BG, axis=-1).astype(np.uint8)
        n, labels = cv2.connectedComponents(fg)
        return [Mask(labels == i, 0.9) for i in range(1, n)]


def _scene(blobs: list[tuple[tuple[int, int, int, int], tuple[int, int, int]]]) -> np.ndarray:
    img = np.full((120, 160, 3), BG, np.uint8)
    for (x0, y0, x1, y1), colour in blobs:
        img[y0:y1, x0:x1] = colour
    return img


RED, GREEN, BLUE, DARK_RED = (220, 30, 30), (30, 200, 40), (40, 40, 210), (200, 40, 35)


@pytest.fixture
def fake() -> Detector:
    return Detector(FakeSegmenter(), FakeDescriber(), threshold=0.8, margin=0.02)


def test_click_then_detect_in_another_frame(fake: Detector) -> None:
    f1 = Frame(_scene([((10, 10, 40, 40), RED), ((100, 60, 140, 100), GREEN)]), 0, 0.0)
    enc = fake.encode(f1, Click(20, 20))
    assert enc.box == Box(10, 10, 40, 40)
    assert enc.score == pytest.approx(0.95)
    f2 = Frame(_scene([((90, 20, 130, 50), RED), ((10, 60, 50, 100), BLUE)]), 1, 0.033)
    for mode in ("guided", "everything"):
        fake.proposals = mode
        found = fake.detect(f2, enc.descriptor)
        assert [d.box for d in found] == [Box(90, 20, 130, 50)], mode
        assert found[0].score > 0.99
        assert found[0].query_index == 0


def test_absent_object_and_look_alike_give_nothing(fake: Detector) -> None:
    q = fake.encode(Frame(_scene([((10, 10, 40, 40), RED)]), 0, 0.0), Box(5, 5, 45, 45)).descriptor
    assert fake.detect(Frame(_scene([((10, 10, 40, 40), GREEN)]), 1, 0.0), q) == []
    twins = Frame(_scene([((10, 10, 40, 40), RED), ((100, 60, 140, 100), DARK_RED)]), 2, 0.0)
    cands = fake.candidates(twins, q)
    assert len(cands) == 2
    assert cands[0].score - cands[0].runner_up < fake.margin
    assert fake.detect(twins, q) == []  # ambiguous: the margin test refuses to pick one


def test_several_queries_label_regions(fake: Detector) -> None:
    f = Frame(_scene([((10, 10, 40, 40), RED), ((100, 60, 140, 100), BLUE)]), 0, 0.0)
    qs = np.stack([fake.encode(f, Click(110, 70)).descriptor, fake.encode(f, Click(20, 20)).descriptor])
    f2 = Frame(_scene([((100, 10, 130, 40), RED), ((10, 60, 50, 100), BLUE)]), 1, 0.0)
    found = {d.query_index: d.box for d in fake.detect(f2, qs)}
    assert found == {0: Box(10, 60, 50, 100), 1: Box(100, 10, 130, 40)}


def test_encoders_run_once_per_frame(fake: Detector) -> None:
    f = Frame(_scene([((10, 10, 40, 40), RED)]), 7, 0.0)
    d = fake.encode(f, Click(20, 20)).descriptor
    fake.describe_region(f, Box(5, 5, 45, 45))
    fake.detect(f, d)
    assert fake.segmenter.embeds == 1
    assert fake.describer.calls == 1
    other = Frame(_scene([((50, 10, 80, 40), RED)]), 7, 0.0)  # same index, other pixels: not a cache hit
    assert fake.detect(other, d)[0].box == Box(50, 10, 80, 40)


def test_guided_without_a_peak_skips_sam(fake: Detector) -> None:
    q = fake.encode(Frame(_scene([((10, 10, 40, 40), RED)]), 0, 0.0), Click(20, 20)).descriptor
    fake.peak_floor = 0.9
    before = fake.segmenter.embeds
    assert fake.detect(Frame(_scene([((10, 10, 40, 40), BLUE)]), 1, 0.0), q) == []
    assert fake.segmenter.embeds == before


def test_template_and_bad_queries(fake: Detector) -> None:
    tpl = _scene([((40, 30, 120, 90), RED)])
    enc = fake.encode(Frame(tpl, 0, 0.0), Template(tpl))
    assert enc.mask is None
    assert enc.score == 1.0
    assert float(enc.descriptor @ _colour_desc(np.array(RED, np.uint8))) > 0.99  # object, not background
    assert enc.queries().shape == (len(fake.template_sides_px), enc.descriptor.shape[0])  # one per scale
    f = Frame(tpl, 0, 0.0)
    with pytest.raises(UnsupportedQueryError, match=r"models\.clip_dir"):
        fake.encode(f, Text("a red square"))
    with pytest.raises(QueryError, match="outside"):
        fake.encode(f, Click(500, 20))
    with pytest.raises(QueryError, match="empty"):
        fake.encode(f, Box(10, 10, 10, 30))
    with pytest.raises(QueryError, match="too small"):
        fake.encode(f, Template(np.zeros((4, 4, 3), np.uint8)))
    with pytest.raises(ValueError, match="proposals"):
        Detector(FakeSegmenter(), FakeDescriber(), proposals="grid")


# ---- the real models on real photos -----------------------------------------------------------------

from tests.pipeline import scenes  # noqa: E402


def _iou(a: Box, b: Box) -> float:
    return iou(a, b)


def _frame(index: int, layout: dict[str, tuple[int, float, float]], texture: str) -> tuple[Frame, dict]:
    """A 640x480 frame of real-photo objects: name -> (height px, left x, top y). Returns (frame, boxes)."""
    names = list(layout)
    placements = [scenes.Placement(scenes.patch(n, layout[n][0]), layout[n][1], layout[n][2]) for n in names]
    image, boxes = scenes.compose(scenes.background(texture), placements)
    return Frame(image, index, index / 30.0), dict(zip(names, boxes, strict=True))


@pytest.fixture(scope="module")
def detector(segmenter, describer) -> Detector:
    # The settings' default threshold: the objects score 0.8-0.99 against their click queries, the best
    # other object ~0.2 lower, a picture of the cat ~0.6 and the other objects <= 0.4 against it
    # (block-9 DINO features; see server/pipeline/models.py).
    return Detector(segmenter, describer, threshold=VisionSettings().similarity_threshold)


@pytest.fixture(scope="module")
def frames() -> dict[str, tuple[Frame, dict]]:
    """A: the first view; B: everything moved and rescaled on another ground; C: B without the cat."""
    a = {"cat": (150, 380, 170), "cup": (110, 60, 40), "astronaut": (140, 60, 300), "rocket": (110, 520, 20)}
    b = {"cat": (170, 60, 250), "cup": (130, 420, 40), "astronaut": (150, 440, 280), "rocket": (120, 150, 30)}
    c = {k: v for k, v in b.items() if k != "cat"}
    return {"A": _frame(0, a, "gravel"), "B": _frame(1, b, "gravel"), "C": _frame(2, c, "gravel")}


def _cat_template(chelsea: np.ndarray) -> np.ndarray:
    """Not a crop of any frame: another crop of the photo, mirrored, at 0.6x, warmer colours."""
    t = cv2.resize(chelsea[20:290, 60:400][:, ::-1], None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
    return np.clip(t.astype(np.float32) * [1.08, 0.95, 0.9] + 8.0, 0, 255).astype(np.uint8)


@pytest.mark.slow
@pytest.mark.models
def test_click_and_box_segment_the_object(detector: Detector, frames: dict) -> None:
    frame, boxes = frames["A"]
    cat = boxes["cat"]
    by_click = detector.encode(frame, Click(*cat.center))
    grown = Box(cat.x0 - 8, cat.y0 - 8, cat.x1 + 8, cat.y1 + 8)
    by_box = detector.encode(frame, grown)
    for enc in (by_click, by_box):
        assert _iou(enc.box, cat) >= 0.8
        assert enc.score > 0.8
        assert enc.mask.area > 0.6 * cat.area
        assert np.linalg.norm(enc.descriptor) == pytest.approx(1.0, abs=1e-4)
    assert float(by_click.descriptor @ by_box.descriptor) > 0.9


@pytest.mark.slow
@pytest.mark.models
def test_template_finds_the_object_among_distractors(detector: Detector, frames: dict, chelsea) -> None:
    frame, boxes = frames["B"]
    q = detector.encode(frame, Template(_cat_template(chelsea)))
    found = detector.detect(frame, q.queries())
    assert found, "the cat was not found"
    assert _iou(found[0].box, boxes["cat"]) >= 0.5
    assert found[0].score >= detector.threshold


@pytest.mark.slow
@pytest.mark.models
def test_several_queries_label_regions_and_modes_agree(detector: Detector, frames: dict) -> None:
    (fa, ba), (fb, bb) = frames["A"], frames["B"]
    queries = np.stack([detector.encode(fa, Click(*ba[n].center)).descriptor for n in ("cup", "cat")])
    results = {}
    for mode in ("guided", "everything"):
        detector.proposals = mode
        try:
            results[mode] = detector.detect(fb, queries)
        finally:
            detector.proposals = "guided"
        best = {}
        for d in results[mode]:
            best.setdefault(d.query_index, d)
        assert set(best) == {0, 1}, mode
        assert _iou(best[0].box, bb["cup"]) >= 0.5, mode
        assert _iou(best[1].box, bb["cat"]) >= 0.5, mode
    cat_g = next(d for d in results["guided"] if d.query_index == 1)
    cat_e = next(d for d in results["everything"] if d.query_index == 1)
    assert _iou(cat_g.box, cat_e.box) >= 0.8
    assert cat_g.score == pytest.approx(cat_e.score, abs=0.05)


@pytest.mark.slow
@pytest.mark.models
def test_absent_object_gives_nothing(detector: Detector, frames: dict) -> None:
    fa, ba = frames["A"]
    q = detector.encode(fa, Click(*ba["cat"].center)).descriptor
    assert detector.detect(frames["C"][0], q) == []
    with pytest.raises(UnsupportedQueryError, match=r"models\.clip_dir"):
        detector.encode(fa, Text("the cat"))


@pytest.mark.slow
@pytest.mark.models
def test_box_check_is_dino_only_and_tells_the_object_from_the_ground(describer, frames: dict) -> None:
    """describe_box / match_in_box / peak_elsewhere need no segmenter (None here) and tell the cat apart."""
    dino_only = Detector(None, describer)
    (fa, ba), (fb, bb) = frames["A"], frames["B"]
    query = dino_only.describe_box(fa, ba["cat"])  # the reference the session's box memory starts from
    ground = Box(290, 200, 380, 270)
    assert all(_iou(ground, b) == 0.0 for b in bb.values())
    cat, cup = dino_only.describe_box(fb, bb["cat"]), dino_only.describe_box(fb, bb["cup"])
    on_ground = dino_only.describe_box(fb, ground)
    assert np.linalg.norm(cat) == pytest.approx(1.0, abs=1e-4)
    assert float(cat @ query) > max(float(cup @ query), float(on_ground @ query)) + 0.1
    match = {n: dino_only.match_in_box(fb, query, b) for n, b in (("cat", bb["cat"]), ("ground", ground))}
    assert match["cat"] > match["ground"] + 0.1
    assert dino_only.peak_elsewhere(fb, query, ground)
    assert not dino_only.peak_elsewhere(fb, query, bb["cat"])
    with pytest.raises(QueryError):
        dino_only.describe_box(fb, Box(700, 10, 720, 30))


@pytest.mark.slow
@pytest.mark.models
@pytest.mark.parametrize("scene", ["apriltag_sine", "turtle_sine"])
def test_template_finds_a_small_simulated_target(detector: Detector, scene: str) -> None:
    """The simulator's 40-60 px targets from a picture of their texture (not a frame crop): only the
    template's small scales match them (TEMPLATE_SIDES_PX)."""
    from sim.scenario import load_scenario
    from sim.template import template_image
    from tests.pipeline.sim_scenes import sim_sequence

    image, truth = next(iter(sim_sequence(scene, 1)))
    frame = Frame(image, 0, 0.0)
    query = detector.encode(frame, Template(template_image(load_scenario(scene))))
    found = detector.detect(frame, query.queries())
    assert found, f"the {scene} target was not found"
    cx, cy = found[0].box.center
    # the cup's truth box is its photo's square, larger than the cup itself: test the centre, not IoU
    assert truth.x0 <= cx <= truth.x1
    assert truth.y0 <= cy <= truth.y1


def test_a_click_whose_mask_is_the_ground_is_prompted_again_with_a_box(fake: Detector) -> None:
    """The fake segmenter returns the whole background for a click on it (as SAM did for a small cup on
    grass); the encoding must then stay within a box around the click, not take the frame."""
    frame = Frame(_scene([((10, 10, 40, 40), RED)]), 0, 0.0)
    enc = fake.encode(frame, Click(100, 70))
    side = 0.2 * min(frame.width, frame.height)
    assert enc.box.x1 - enc.box.x0 <= 1.2 * side + 2  # the box prompt grown by 10 % each side
    assert enc.box.y1 - enc.box.y0 <= 1.2 * side + 2
    assert enc.box.x0 <= 100 <= enc.box.x1
    assert enc.box.y0 <= 70 <= enc.box.y1
    small = fake.encode(frame, Click(20, 20))  # an object's own mask is kept as it is
    assert small.box == Box(10, 10, 40, 40)
