"""The torch backend through the pipeline's own Describer, Segmenter and Detector, each part checked against
the transformers model it wraps; text queries with a random CLIP through `tar-gcs detect`.

Random weights: these prove the wiring (the same numbers as transformers' own forward, shapes, the
refusals), not that anything is found for a reason."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import skimage.data
import torch

from server.pipeline.describe import IMAGENET_MEAN, IMAGENET_STD
from server.pipeline.detect import load_detector
from server.pipeline.model_settings import ModelSettings
from server.pipeline.models import load_describer, load_segmenter
from server.pipeline.text_query import TextNotFoundError
from server.pipeline.torch_backend.checkpoints import load_pretrained
from server.pipeline.types import Box, Frame, Text
from tests.pipeline.test_cli_detect import _cli, _run


def _settings(tiny_dirs: dict[str, Path], **kw) -> ModelSettings:
    return ModelSettings(
        backend="torch", dino_dir=tiny_dirs["dino"], sam_dir=tiny_dirs["sam"], device="cpu", **kw
    )


def _picture() -> np.ndarray:
    import cv2

    return cv2.resize(skimage.data.astronaut(), (640, 480), interpolation=cv2.INTER_AREA)


def test_dino_features_are_the_checkpoints_hidden_state_after_three_quarters_of_its_blocks(tiny_dirs) -> None:
    describer = load_describer(_settings(tiny_dirs, dino_short_side_px=112))
    image = _picture()
    fmap = describer.features(image)
    hin, win = describer.input_size((480, 640))
    assert fmap.grid_hw == (hin // 14, win // 14) == (8, 11)
    assert describer.dim == 384
    model = load_pretrained(tiny_dirs["dino"], "dino_dir", "cpu")
    import cv2

    x = cv2.resize(image, (win, hin), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    x = torch.from_numpy(((x - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None].copy())
    with torch.no_grad():
        hidden = model(pixel_values=x, output_hidden_states=True).hidden_states[3]  # of 4 blocks, 3 run
    want = hidden[0, 1:].reshape(8, 11, 384).numpy()
    want = want / np.linalg.norm(want, axis=-1, keepdims=True)
    np.testing.assert_allclose(fmap.patches, want, atol=1e-5)


def _decoder_feeds(emb, coords: np.ndarray, labels: list[int]) -> dict[str, np.ndarray]:
    return {
        "image_embeddings": emb.embedding,
        "point_coords": coords.reshape(1, -1, 2).astype(np.float32),
        "point_labels": np.array([labels], np.float32),
        "mask_input": np.zeros((1, 1, 256, 256), np.float32),
        "has_mask_input": np.zeros(1, np.float32),
        "orig_im_size": np.array([480, 640], np.float32),
    }


def test_sam_prompts_give_transformers_own_masks_chosen_as_sams_export_does(tiny_dirs) -> None:
    segmenter = load_segmenter(_settings(tiny_dirs))
    emb = segmenter.embed(_picture())
    assert emb.embedding.shape == (1, 256, 64, 64)
    box = Box(150, 40, 420, 330)
    mask = segmenter.box(emb, box)
    assert mask.mask.shape == (480, 640)
    assert 0.0 <= mask.score <= 1.0
    model = load_pretrained(tiny_dirs["sam"], "sam_dir", "cpu")
    s = emb.scale
    corners = np.array([[box.x0, box.y0], [box.x1, box.y1]], np.float32) * s
    image = torch.from_numpy(emb.embedding)
    # a box alone (2 prompt points): the best of SAM's three masks
    ours = segmenter.decoder.run(_decoder_feeds(emb, corners, [2, 3]))
    with torch.no_grad():
        ref = model(
            image_embeddings=image,
            input_boxes=torch.from_numpy(corners.reshape(1, 1, 4)),
            multimask_output=True,
        )
    best = int(ref.iou_scores[0, 0].argmax())
    np.testing.assert_allclose(ours[2][0, 0], ref.pred_masks[0, 0, best].numpy(), atol=1e-4)  # low-res logits
    np.testing.assert_allclose(ours[1][0, 0], float(ref.iou_scores[0, 0, best]), atol=1e-5)
    assert ours[0].shape == (1, 1, 480, 640)
    # a click and a background point in the box (4 prompt points): the single-mask output
    points = np.array([[280, 180], [160, 60]], np.float32) * s
    ours = segmenter.decoder.run(_decoder_feeds(emb, np.concatenate([points, corners]), [1, 0, 2, 3]))
    with torch.no_grad():
        ref = model(
            image_embeddings=image,
            input_points=torch.from_numpy(points.reshape(1, 1, 2, 2)),
            input_labels=torch.tensor([[[1, 0]]]),
            input_boxes=torch.from_numpy(corners.reshape(1, 1, 4)),
            multimask_output=False,
        )
    np.testing.assert_allclose(ours[2][0, 0], ref.pred_masks[0, 0, 0].numpy(), atol=1e-4)
    np.testing.assert_allclose(ours[1][0, 0], float(ref.iou_scores[0, 0, 0]), atol=1e-5)


def test_the_detector_encodes_click_and_box_on_torch_models(tiny_dirs) -> None:
    detector = load_detector(_settings(tiny_dirs), proposals="guided", threshold=0.5, margin=0.02)
    frame = Frame(_picture(), 0, 0.0)
    enc = detector.encode(frame, Box(100, 50, 400, 400))
    assert enc.descriptor.shape == (384,)
    assert np.linalg.norm(enc.descriptor) == pytest.approx(1.0, abs=1e-5)
    assert enc.box is not None
    assert enc.box.x0 >= 70  # kept inside the box grown by 10 % of its size on each side
    assert enc.box.x1 <= 430


def test_a_box_query_is_tracked_on_the_torch_models(tiny_dirs) -> None:
    """A whole TrackSession (acquisition, calibration, checks) on the torch DINO and SAM, in process."""
    from server.pipeline.session import TrackSession
    from server.pipeline.types import RedetectLevel, TrackStatus
    from tests.pipeline.test_session import feed, make_frames

    detector = load_detector(_settings(tiny_dirs), proposals="guided", threshold=0.5, margin=0.02)
    frames, truth = make_frames(24)
    with TrackSession(detector, redetect=RedetectLevel.OPERATOR, tau_frames=5) as session:
        session.set_queries([truth[0]])
        states = [s for s, _ in feed(session, frames)]
    assert all(s.error is None for s in states), states[-1].error
    assert states[-1].state == TrackStatus.TRACKING
    assert sum(s.box is not None for s in states) == len(frames)  # a box is tracked from its own frame


@pytest.mark.models
def test_clip_probabilities_are_transformers_own(tiny_dirs) -> None:
    from server.pipeline.torch_backend.text import NEGATIVE_PROMPTS, PROMPT, load_text_matcher

    matcher = load_text_matcher(tiny_dirs["clip"], "cpu")
    rng = np.random.default_rng(1)
    crops = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for h, w in ((40, 90), (64, 64), (120, 30))]
    scores = matcher.score("  a   red box ", crops)
    assert scores.probabilities.shape == (3,)
    texts = [PROMPT.format("a red box")] + [PROMPT.format(n) for n in NEGATIVE_PROMPTS]
    tok = matcher.tokenizer(texts, padding=True, return_tensors="pt")
    pixels = torch.from_numpy(np.stack([matcher._pixels(c) for c in crops]))
    with torch.no_grad():
        out = matcher.model(
            input_ids=tok["input_ids"], attention_mask=tok["attention_mask"], pixel_values=pixels
        )
    want = out.logits_per_image.softmax(dim=1)[:, 0].numpy()
    np.testing.assert_allclose(scores.probabilities, want, atol=1e-5)
    matcher.accept = 1.01  # nothing is that probable
    assert matcher.score("a red box", crops).best is None


@pytest.mark.slow
@pytest.mark.models
def test_detect_text_with_a_random_clip_answers_json(tiny_dirs, tmp_path: Path) -> None:
    import cv2

    image = tmp_path / "scene.png"
    cv2.imwrite(str(image), _picture()[:, :, ::-1])
    done = _run(
        str(image), "--text", "a box", "--json", env={"TAR_GCS_MODELS__CLIP_DIR": str(tiny_dirs["clip"])}
    )
    assert done.returncode == 0, done.stderr
    answer = json.loads(done.stdout)
    assert set(answer) == {"box", "score", "mask_area", "reason"}
    assert 0.0 <= answer["score"] <= 1.0
    if answer["box"] is None:  # a random CLIP rarely finds "a box" more probable than the ground
        assert "looks like 'a box'" in answer["reason"]
        assert answer["mask_area"] == 0
    else:
        assert answer["score"] >= 0.5
        assert answer["mask_area"] > 0


@pytest.mark.slow
@pytest.mark.models
def test_a_found_text_region_is_encoded_like_a_click(tiny_dirs) -> None:
    detector = load_detector(
        ModelSettings(clip_dir=tiny_dirs["clip"], device="cpu"),
        proposals="guided",
        threshold=0.5,
        margin=0.02,
    )
    frame = Frame(_picture(), 0, 0.0)
    detector.texter.accept = 0.0  # every region qualifies: the most probable one is the answer
    enc = detector.encode(frame, Text("a person"))
    assert enc.box is not None
    assert enc.mask is not None
    assert enc.mask.box() == enc.box
    assert enc.descriptor.shape == (384,)  # the embedded DINO's pooled descriptor of that mask
    assert 0.0 < enc.score <= 1.0
    detector.texter.accept = 1.01
    with pytest.raises(TextNotFoundError, match=r"looks like 'a person'"):
        detector.encode(frame, Text("a person"))


@pytest.mark.slow
def test_a_wrong_clip_directory_is_one_line_naming_the_setting(tiny_dirs, tmp_path: Path) -> None:
    import cv2

    image = tmp_path / "scene.png"
    cv2.imwrite(str(image), np.zeros((60, 80, 3), np.uint8))
    done = _run(
        str(image), "--text", "a box", "--json", env={"TAR_GCS_MODELS__CLIP_DIR": str(tiny_dirs["dino"])}
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "models.clip_dir" in lines[0]
    assert "holds a 'dinov2' checkpoint, not 'clip'" in lines[0]
    assert done.stdout == ""


@pytest.mark.slow
@pytest.mark.models
def test_track_text_that_is_nowhere_goes_idle_saying_so(tmp_path: Path) -> None:
    """`tar-gcs track --text` through the model process: a CLIP for which nothing is the named object."""
    import subprocess

    import cv2

    from tests.torch_backend.tiny import make_clip

    clip = make_clip(tmp_path / "clip", logit_scale=-30.0)
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
    for k in range(20):
        writer.write(np.roll(_picture()[:, :, ::-1], 4 * k, axis=1))
    writer.release()
    jsonl = tmp_path / "out.jsonl"
    done = subprocess.run(
        [*_cli(), "track", str(video), "--text", "a dark bottle", "--fast", "--jsonl", str(jsonl)],
        capture_output=True, text=True, timeout=300, check=False,
        env={**os.environ, "TAR_GCS_MODELS__CLIP_DIR": str(clip)},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert rows[0]["state"] == "acquiring"
    assert rows[-1]["state"] == "idle"
    assert all(r["box"] is None for r in rows)
    assert "no region of frame 0 looks like 'a dark bottle'" in rows[-1]["error"]
    assert "probability 0.11 < 0.50" in rows[-1]["error"]  # 1 / (1 + 8 background words)
