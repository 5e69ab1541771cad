"""The torch backend (optional extra `pip install -e ".[torch]"`): Hugging Face checkpoints of DINOv2, SAM
and CLIP, run with torch on the CPU or a GPU, behind the same interfaces as the embedded ONNX files.

- checkpoints.py: loading a `save_pretrained` directory offline, with errors that name the setting;
- modules.py: the DINOv2 / SAM checkpoints as modules with the ONNX graphs' inputs and outputs;
- torch_model.py: such a module as a pipeline model (`name`, `inputs`, `outputs`, `run`);
- text.py: CLIP text queries (text -> the SAM region its crop matches);
- export.py: the modules written as ONNX files the default path runs, checked against torch.

Nothing here is imported unless the settings ask for torch (`models.backend: torch` or `models.clip_dir`).
"""

from __future__ import annotations

from types import ModuleType

from server.pipeline.errors import ModelError

EXTRA_HINT = 'install the optional extra: pip install -e ".[torch]" (or make setup TORCH=1)'


def import_torch() -> ModuleType:
    """The torch module, or ModelError saying how to install the extra."""
    try:
        import torch
        import transformers  # noqa: F401  (the checkpoints' code)
    except ImportError as exc:
        raise ModelError(
            f"the torch backend needs torch and transformers ({exc.name} is missing): {EXTRA_HINT}"
        ) from exc
    return torch
