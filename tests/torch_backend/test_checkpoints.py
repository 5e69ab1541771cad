"""Checkpoint directories: each wrong one is refused in one line that names its setting."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from server.pipeline.errors import ModelError
from server.pipeline.model_settings import ModelSettings
from server.pipeline.torch_backend.checkpoints import load_pretrained, pick_device


def test_each_kind_loads_offline(tiny_dirs: dict[str, Path]) -> None:
    kinds = {"clip": "CLIPModel", "dino": "Dinov2Model", "sam": "SamModel"}
    for key, cls in kinds.items():
        model = load_pretrained(tiny_dirs[key], f"{key}_dir", "cpu")
        assert type(model).__name__ == cls
        assert not model.training


def test_a_missing_directory_names_the_setting(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"models\.sam_dir = .*nope is not a directory"):
        load_pretrained(tmp_path / "nope", "sam_dir", "cpu")


def test_a_directory_without_config_names_the_setting(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"models\.dino_dir = .* has no config\.json"):
        load_pretrained(tmp_path, "dino_dir", "cpu")


def test_the_wrong_kind_of_checkpoint_says_what_it_holds(tiny_dirs: dict[str, Path]) -> None:
    with pytest.raises(ModelError, match=r"models\.dino_dir = .* holds a 'clip' checkpoint, not 'dinov2'"):
        load_pretrained(tiny_dirs["clip"], "dino_dir", "cpu")


def test_a_directory_without_weights_is_refused(tiny_dirs: dict[str, Path], tmp_path: Path) -> None:
    shutil.copy(tiny_dirs["sam"] / "config.json", tmp_path / "config.json")
    with pytest.raises(ModelError, match=r"models\.sam_dir = .* has no weights"):
        load_pretrained(tmp_path, "sam_dir", "cpu")


def test_corrupt_weights_are_a_model_error(tiny_dirs: dict[str, Path], tmp_path: Path) -> None:
    shutil.copy(tiny_dirs["dino"] / "config.json", tmp_path / "config.json")
    (tmp_path / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ModelError, match=r"models\.dino_dir = .*cannot load the dinov2 checkpoint"):
        load_pretrained(tmp_path, "dino_dir", "cpu")


def test_an_unreadable_config_is_a_model_error(tmp_path: Path) -> None:
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ModelError, match=r"models\.clip_dir = .*config\.json is unreadable"):
        load_pretrained(tmp_path, "clip_dir", "cpu")
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(ModelError, match=r"holds a 'bert' checkpoint, not 'clip'"):
        load_pretrained(tmp_path, "clip_dir", "cpu")


def test_a_clip_directory_without_tokenizer_files_is_refused(
    tiny_dirs: dict[str, Path], tmp_path: Path
) -> None:
    from server.pipeline.torch_backend.text import load_text_matcher

    for name in ("config.json", "model.safetensors"):
        shutil.copy(tiny_dirs["clip"] / name, tmp_path / name)
    with pytest.raises(ModelError, match=r"models\.clip_dir = .* has no tokenizer files"):
        load_text_matcher(tmp_path, "cpu")


def test_a_dino_of_another_width_is_refused_by_the_tracker(tmp_path: Path) -> None:
    from server.pipeline.models import load_describer
    from tests.torch_backend.tiny import make_dino

    make_dino(tmp_path / "wide", width=96, layers=2)
    settings = ModelSettings(backend="torch", dino_dir=tmp_path / "wide", device="cpu")
    with pytest.raises(ModelError, match=r"a DINOv2 of width 96; the tracker's descriptors are 384-d"):
        load_describer(settings)


def test_a_half_precision_checkpoint_runs_in_float32(tmp_path: Path) -> None:
    import numpy as np

    from server.pipeline.models import load_describer
    from tests.torch_backend.tiny import make_dino

    make_dino(tmp_path / "half", layers=2, half=True)
    describer = load_describer(ModelSettings(backend="torch", dino_dir=tmp_path / "half", device="cpu"))
    fmap = describer.features(np.zeros((112, 112, 3), np.uint8))
    assert fmap.patches.dtype == np.float32
    assert np.isfinite(fmap.patches).all()


def test_the_device_choice() -> None:
    import torch

    assert pick_device("cpu") == "cpu"
    assert pick_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ModelError, match=r"models\.device = cuda, but torch sees no CUDA GPU"):
            pick_device("cuda")


def test_the_torch_backend_needs_its_directories() -> None:
    from server.pipeline.models import load_describer, load_segmenter

    settings = ModelSettings(backend="torch")
    with pytest.raises(ModelError, match=r"models\.backend = torch needs models\.dino_dir"):
        load_describer(settings)
    with pytest.raises(ModelError, match=r"models\.backend = torch needs models\.sam_dir"):
        load_segmenter(settings)


@pytest.mark.slow
def test_models_verify_loads_each_checkpoint_directory(tiny_dirs: dict[str, Path]) -> None:
    import os
    import subprocess

    from tests.pipeline.test_cli_detect import _cli

    def verify(sam: Path) -> subprocess.CompletedProcess:
        dirs = {"DINO_DIR": tiny_dirs["dino"], "SAM_DIR": sam, "CLIP_DIR": tiny_dirs["clip"]}
        env = {**os.environ, "TAR_GCS_MODELS__BACKEND": "torch"}
        env.update({f"TAR_GCS_MODELS__{k}": str(v) for k, v in dirs.items()})
        return subprocess.run(
            [*_cli(), "models", "verify"], capture_output=True, text=True, env=env, timeout=120
        )

    good = verify(tiny_dirs["sam"])
    assert good.returncode == 0, good.stderr
    assert [line.split()[:2] for line in good.stdout.splitlines()] == [
        ["ok", "dino"],
        ["ok", "sam"],
        ["ok", "clip"],
    ]
    bad = verify(tiny_dirs["clip"])
    assert bad.returncode == 2
    assert "FAIL  sam" in bad.stderr
    assert "models.sam_dir = " in bad.stderr
    assert "holds a 'clip' checkpoint, not 'sam'" in bad.stderr
