"""The torch backend's tests: they run where the optional extra is installed (make test TORCH=1) and skip
elsewhere. Their checkpoints are tiny random-weight ones made here (tests/torch_backend/tiny.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch", reason="the torch extra is not installed (make setup TORCH=1)")
pytest.importorskip("transformers", reason="the torch extra is not installed (make setup TORCH=1)")


@pytest.fixture(scope="session")
def tiny_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"clip": dir, "dino": dir, "sam": dir}: save_pretrained directories with random weights."""
    from tests.torch_backend.tiny import make_clip, make_dino, make_sam

    root = tmp_path_factory.mktemp("hf")
    return {"clip": make_clip(root / "clip"), "dino": make_dino(root / "dino"), "sam": make_sam(root / "sam")}
