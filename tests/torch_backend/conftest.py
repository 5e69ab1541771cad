"""The torch backend's tests: they run where the optional extra is installed (make test TORCH=1) and are not
collected elsewhere (tests/test_torch_extra_absent.py checks what the station says without it). Their
checkpoints are tiny random-weight ones made here (tests/torch_backend/tiny.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def _installed(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a module blocked in sys.modules has no spec
        return False


HAVE_EXTRA = _installed("torch") and _installed("transformers")
if not HAVE_EXTRA:  # their modules import torch at the top
    collect_ignore_glob = ["test_*.py"]


@pytest.fixture(scope="session")
def tiny_dirs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"clip": dir, "dino": dir, "sam": dir}: save_pretrained directories with random weights."""
    from tests.torch_backend.tiny import make_clip, make_dino, make_sam

    root = tmp_path_factory.mktemp("hf")
    return {"clip": make_clip(root / "clip"), "dino": make_dino(root / "dino"), "sam": make_sam(root / "sam")}
