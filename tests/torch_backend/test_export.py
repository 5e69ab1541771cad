"""`tar-gcs models export`: the ONNX files it writes agree with torch, through the pipeline's ONNX path."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import skimage.data

from server.pipeline.describe import Describer
from server.pipeline.errors import ModelError
from server.pipeline.model_settings import ModelSettings
from server.pipeline.models import load_describer, load_segmenter
from server.pipeline.runtime import OnnxModel
from server.pipeline.segment import Segmenter
from server.pipeline.torch_backend.export import export_checkpoint
from server.pipeline.types import Box
from tests.pipeline.test_cli_detect import _cli


def _picture() -> np.ndarray:
    import cv2

    return cv2.resize(skimage.data.coffee(), (640, 480), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def exported(tiny_dirs, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("onnx")
    files = {
        e.setting: e.path
        for d in ("dino", "sam")
        for e in export_checkpoint(tiny_dirs[d], out, lambda m: None)
    }
    assert set(files) == {"dino_path", "sam_encoder_path", "sam_decoder_path"}
    return files


def test_exported_dino_gives_the_torch_features(tiny_dirs, exported) -> None:
    torch_side = load_describer(ModelSettings(backend="torch", dino_dir=tiny_dirs["dino"], device="cpu"))
    onnx_side = Describer(OnnxModel(exported["dino_path"]))
    for hw in ((480, 640), (300, 500)):  # H and W stay dynamic in the file
        image = _picture()[: hw[0], : hw[1]]
        a, b = torch_side.features(image), onnx_side.features(image)
        assert a.grid_hw == b.grid_hw
        assert float(np.max(np.abs(a.patches - b.patches))) < 1e-4


def test_exported_sam_gives_the_torch_masks(tiny_dirs, exported) -> None:
    torch_side = load_segmenter(ModelSettings(backend="torch", sam_dir=tiny_dirs["sam"], device="cpu"))
    onnx_side = Segmenter(OnnxModel(exported["sam_encoder_path"]), OnnxModel(exported["sam_decoder_path"]))
    image = _picture()
    ea, eb = torch_side.embed(image), onnx_side.embed(image)
    assert float(np.max(np.abs(ea.embedding - eb.embedding))) < 1e-4
    for prompt in (
        {"box": Box(100, 80, 420, 400)},
        {"points": np.array([[300.0, 200.0]]), "labels": np.array([1])},
    ):
        a, b = torch_side.predict(ea, **prompt), onnx_side.predict(eb, **prompt)
        assert a.score == pytest.approx(b.score, abs=1e-4)
        assert a.mask.shape == b.mask.shape == (480, 640)
        differ = int(np.count_nonzero(a.mask != b.mask))
        assert differ <= 10, f"{differ} pixels differ"  # only logits within 1e-4 of 0 may fall either way


def test_clip_is_not_exported(tiny_dirs, tmp_path) -> None:
    with pytest.raises(ModelError, match=r"holds a 'clip' checkpoint: export takes DINOv2 or SAM"):
        export_checkpoint(tiny_dirs["clip"], tmp_path, lambda m: None)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_the_export_command_prints_the_settings_to_use(tiny_dirs, tmp_path) -> None:
    done = subprocess.run(
        [*_cli(), "models", "export", "--from-dir", str(tiny_dirs["dino"]), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"dino_path: {tmp_path / 'dinov2_tokens.onnx'}" in done.stdout
    assert "agrees with torch, max |diff|" in done.stderr
    assert (tmp_path / "dinov2_tokens.onnx").is_file()
    bad = subprocess.run(
        [*_cli(), "models", "export", "--from-dir", str(tmp_path / "nothing")],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1
    assert "not a Hugging Face checkpoint directory" in bad.stderr
