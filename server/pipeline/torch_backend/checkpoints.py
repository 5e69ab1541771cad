"""Hugging Face checkpoint directories (what `save_pretrained` writes), loaded offline, and the torch device.

A directory is named by a setting (`models.clip_dir`, `models.dino_dir`, `models.sam_dir`); every refusal
names that setting and says what was found, so the operator knows which line of the config to fix.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

from server.pipeline.errors import ModelError, first_line
from server.pipeline.torch_backend import import_torch

# The transformers model types each setting accepts (config.json "model_type").
MODEL_TYPES = {"clip_dir": ("clip",), "dino_dir": ("dinov2",), "sam_dir": ("sam",)}


def model_type(path: Path, setting: str) -> str:
    """The checkpoint's model type, or ModelError naming `models.<setting>` when the directory is not one
    of the kinds that setting takes."""
    where = f"models.{setting} = {path}"
    if not path.is_dir():
        raise ModelError(
            f"{where} is not a directory (a Hugging Face checkpoint directory: config.json + weights)"
        )
    config = path / "config.json"
    try:
        kind = json.loads(config.read_text()).get("model_type")
    except FileNotFoundError:
        raise ModelError(f"{where} has no config.json (not a save_pretrained directory)") from None
    except (OSError, ValueError, AttributeError) as exc:
        raise ModelError(f"{where}: config.json is unreadable ({exc})") from None
    want = MODEL_TYPES[setting]
    if kind not in want:
        raise ModelError(f"{where} holds a {kind!r} checkpoint, not {' or '.join(repr(w) for w in want)}")
    if not any(path.glob("*.safetensors")) and not any(path.glob("*.bin")):
        raise ModelError(f"{where} has no weights (model.safetensors)")
    return str(kind)


def load_pretrained(path: Path, setting: str, device: str) -> Any:
    """The checkpoint's transformers model, in eval mode on `device`, loaded without any network.

    Raises:
        ModelError: not a directory of the setting's kind, or transformers could not load it.
    """
    path = Path(path).expanduser()
    kind = model_type(path, setting)
    import_torch()  # else transformers' own import error would say less
    import torch
    import transformers

    transformers.utils.logging.disable_progress_bar()  # "Loading weights" bars would fill the logs
    cls = getattr(transformers, {"clip": "CLIPModel", "dinov2": "Dinov2Model", "sam": "SamModel"}[kind])
    try:  # float32 whatever the file holds: the pipeline feeds float32 (a half checkpoint loads as half)
        model = cls.from_pretrained(str(path), local_files_only=True, dtype=torch.float32)
    except Exception as exc:  # transformers and safetensors raise many kinds (e.g. SafetensorError)
        raise ModelError(
            f"models.{setting} = {path}: cannot load the {kind} checkpoint ({first_line(exc)})"
        ) from None
    return model.eval().to(device)


def set_threads(threads: int) -> None:
    """torch's intra-op threads for the models (runtime.model_threads: the cores less one, so the fast
    path keeps a core, as onnxruntime's) and one inter-op thread."""
    torch = import_torch()
    torch.set_num_threads(max(1, int(threads)))
    # torch allows this once per process, before any parallel work: a second call finds it set already
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(1)


def pick_device(device: str) -> str:
    """ "auto" -> "cuda" when torch sees a GPU, else "cpu"; "cuda" without one -> ModelError."""
    torch = import_torch()
    has_gpu = bool(torch.cuda.is_available())
    if device == "auto":
        return "cuda" if has_gpu else "cpu"
    if device == "cuda" and not has_gpu:
        raise ModelError("models.device = cuda, but torch sees no CUDA GPU (use auto or cpu)")
    return device
