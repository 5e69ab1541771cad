"""Describer: real DINOv2-S features on real photos; pooling, similarity maps; a tolerant interface."""

from __future__ import annotations

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from server.pipeline.describe import Describer, FeatureMap, unit
from server.pipeline.errors import QueryError
from server.pipeline.runtime import OnnxModel
from server.pipeline.segment import Segmenter
from server.pipeline.types import Box
from tests.pipeline.scenes import Placement, background, compose, patch

pytestmark = pytest.mark.models


@pytest.fixture(scope="module")
def cat_features(describer: Describer, chelsea: np.ndarray) -> FeatureMap:
    return describer.features(chelsea)


@pytest.mark.parametrize(
    ("hw", "expected"),
    [((480, 640), (336, 448)), ((640, 480), (448, 336)), ((300, 451), (336, 504)), ((336, 336), (336, 336))],
)
def test_input_size_keeps_aspect_in_multiples_of_14(describer: Describer, hw, expected) -> None:
    assert describer.input_size(hw) == expected


def test_features_of_a_640x480_frame(describer: Describer, chelsea: np.ndarray) -> None:
    frame = cv2.resize(chelsea, (640, 480))
    f = describer.features(frame)
    assert f.grid_hw == (24, 32)
    assert f.dim == 384
    assert f.patches.dtype == np.float32
    assert f.image_hw == (480, 640)
    np.testing.assert_allclose(np.linalg.norm(f.patches, axis=2), 1.0, atol=1e-4)
    assert np.linalg.norm(f.cls) == pytest.approx(1.0, abs=1e-4)


def test_input_size_can_be_chosen(describer: Describer, chelsea: np.ndarray) -> None:
    assert describer.features(chelsea, input_hw=(224, 294)).grid_hw == (16, 21)
    with pytest.raises(QueryError, match="multiples of 14"):
        describer.features(chelsea, input_hw=(225, 294))


def test_same_object_flipped_and_rescaled_is_closer_than_another(
    segmenter: Segmenter, describer: Describer, chelsea: np.ndarray, coffee: np.ndarray
) -> None:
    def pooled(img: np.ndarray, x: float, y: float) -> np.ndarray:
        mask = segmenter.point(segmenter.embed(img), x, y).mask
        return describer.features(img).pool(mask)

    cat = pooled(chelsea, 200, 200)
    flipped = np.ascontiguousarray(cv2.resize(chelsea[:, ::-1], None, fx=0.7, fy=0.7))
    cat2 = pooled(flipped, flipped.shape[1] - 1 - 200 * 0.7, 200 * 0.7)
    cup = pooled(coffee, 290, 150)
    for d in (cat, cat2, cup):
        assert d.shape == (384,)
        assert np.linalg.norm(d) == pytest.approx(1.0, abs=1e-4)
    assert cat @ cat2 > cat @ cup + 0.2
    assert cat @ cat2 > cat2 @ cup + 0.2


def test_similarity_map_finds_the_object_after_the_scene_reshuffles(describer: Describer) -> None:
    # Query from one frame; in a later frame every object has moved and the cat has shrunk. (Queries from a
    # picture with another background match far worse: these features carry much of the scene's context.)
    names = ["cat", "cup", "astronaut"]
    spots = [(40, 60), (360, 60), (200, 280)]
    first, boxes = compose(
        background("grass"), [Placement(patch(n, 140), *xy) for n, xy in zip(names, spots, strict=True)]
    )
    query = describer.features(first).pool_box(boxes[0])
    moved = [
        Placement(patch(n, 110 if n == "cat" else 140), *spots[k])
        for n, k in zip(names, (1, 2, 0), strict=True)
    ]
    later, boxes = compose(background("grass"), moved)
    f = describer.features(later)
    sim = f.similarity(query)
    assert sim.shape == f.grid_hw
    assert sim.dtype == np.float32
    pooled = [float(f.pool_box(b) @ query) for b in boxes]
    # Block-9 features (models.py): the cat ~0.2 above the best other object here (final layer: ~0.5).
    assert pooled[0] > max(pooled[1:]) + 0.12
    up = f.similarity_image(query)
    assert up.shape == later.shape[:2]
    y, x = np.unravel_index(np.argmax(up), up.shape)
    cat = boxes[0]
    assert cat.x0 <= x < cat.x1
    assert cat.y0 <= y < cat.y1


def test_pool_small_and_empty_masks(cat_features: FeatureMap) -> None:
    h, w = cat_features.image_hw
    one = np.zeros((h, w), bool)
    one[150, 225] = True
    d = cat_features.pool(one)
    assert np.isfinite(d).all()
    i, j = cat_features.patch_at(225, 150)
    np.testing.assert_allclose(d, cat_features.patches[i, j], atol=1e-5)
    with pytest.raises(QueryError, match="empty"):
        cat_features.pool(np.zeros((h, w), bool))
    with pytest.raises(QueryError, match="does not match"):
        cat_features.pool(np.ones((h + 1, w), bool))


def test_pool_box_equals_pool_of_its_mask(cat_features: FeatureMap) -> None:
    h, w = cat_features.image_hw
    m = np.zeros((h, w), bool)
    m[40:200, 100:300] = True
    np.testing.assert_allclose(cat_features.pool_box(Box(100, 40, 300, 200)), cat_features.pool(m), atol=1e-6)


def test_describe_whole_picture(describer: Describer, chelsea: np.ndarray, rocket: np.ndarray) -> None:
    a = describer.describe(chelsea)
    b = describer.describe(np.ascontiguousarray(chelsea[:, ::-1]))
    c = describer.describe(rocket)
    assert a.shape == (384,)
    assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-4)
    assert a @ b > a @ c


def _toy_dino(path, dim: int = 8) -> None:
    """A patch-embedding-only 'ViT': 'pixel_values' in, 'last_hidden_state' (1, h*w, dim) out, no CLS."""
    rng = np.random.default_rng(0)
    weight = helper.make_tensor(
        "w", TensorProto.FLOAT, (dim, 3, 14, 14), rng.normal(size=(dim, 3, 14, 14)).ravel()
    )
    nodes = [
        helper.make_node("Conv", ["pixel_values", "w"], ["c"], kernel_shape=[14, 14], strides=[14, 14]),
        helper.make_node(
            "Constant", [], ["s"], value=helper.make_tensor("sv", TensorProto.INT64, (3,), [1, dim, -1])
        ),
        helper.make_node("Reshape", ["c", "s"], ["r"]),
        helper.make_node("Transpose", ["r"], ["last_hidden_state"], perm=[0, 2, 1]),
    ]
    graph = helper.make_graph(
        nodes,
        "toy",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, "h", "w"])],
        [helper.make_tensor_value_info("last_hidden_state", TensorProto.FLOAT, [1, "t", dim])],
        initializer=[weight],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))


def test_other_export_names_and_no_cls_are_accepted(tmp_path, chelsea: np.ndarray) -> None:
    _toy_dino(tmp_path / "toy.onnx")
    d = Describer(OnnxModel(tmp_path / "toy.onnx", threads=1), short_side_px=112)
    f = d.features(chelsea)
    assert f.grid_hw == (8, 12)
    assert f.dim == 8
    np.testing.assert_allclose(f.cls, unit(f.patches.reshape(-1, 8).mean(axis=0)), atol=1e-6)
