"""The torch backend's models from settings: DINOv2 and SAM as pipeline models, CLIP as a TextMatcher."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from server.pipeline.errors import ModelError
from server.pipeline.runtime import TensorSpec

if TYPE_CHECKING:
    from server.pipeline.model_settings import ModelSettings
    from server.pipeline.torch_backend.text import TextMatcher
    from server.pipeline.torch_backend.torch_model import TorchModel

FLOAT = "tensor(float)"


def _dir(settings: ModelSettings, setting: str) -> Path:
    path = getattr(settings, setting)
    if path is None:
        raise ModelError(
            f"models.backend = torch needs models.{setting}: a Hugging Face checkpoint directory"
        )
    return Path(path).expanduser()


def device_of(settings: ModelSettings) -> str:
    """The settings' torch device; torch's threads set from `models.threads` on the way."""
    from server.pipeline.runtime import model_threads
    from server.pipeline.torch_backend.checkpoints import pick_device, set_threads

    set_threads(model_threads(settings.threads))
    return pick_device(settings.device)


def dino_model(settings: ModelSettings) -> TorchModel:
    """models.dino_dir's DINOv2 as a model with the embedded file's interface (modules.DinoTokens)."""
    path, device = _dir(settings, "dino_dir"), device_of(settings)  # device_of: torch is there, or why not
    from server.pipeline.torch_backend.checkpoints import load_pretrained
    from server.pipeline.torch_backend.modules import DinoTokens
    from server.pipeline.torch_backend.torch_model import TorchModel

    module = DinoTokens(load_pretrained(path, "dino_dir", device))
    check_descriptor_dim(module.dim, path)
    specs = dino_specs(module.dim)
    return TorchModel(f"{path.name}:dino", module, *specs, device=device)


def sam_models(settings: ModelSettings) -> tuple[TorchModel, TorchModel]:
    """models.sam_dir's SAM as (image encoder, prompt decoder) with the ONNX interfaces (modules.py)."""
    path, device = _dir(settings, "sam_dir"), device_of(settings)  # device_of: torch is there, or why not
    from server.pipeline.torch_backend.checkpoints import load_pretrained
    from server.pipeline.torch_backend.modules import SamImageEncoder, SamPromptDecoder
    from server.pipeline.torch_backend.torch_model import TorchModel

    model = load_pretrained(path, "sam_dir", device)
    enc_in, enc_out, dec_in, dec_out = sam_specs(model.config)
    return (
        TorchModel(f"{path.name}:sam-encoder", SamImageEncoder(model), enc_in, enc_out, device=device),
        TorchModel(f"{path.name}:sam-decoder", SamPromptDecoder(model), dec_in, dec_out, device=device),
    )


def text_matcher(settings: ModelSettings) -> TextMatcher | None:
    """models.clip_dir's CLIP, or None when it is not set (text queries are then refused)."""
    if settings.clip_dir is None:
        return None
    device = device_of(settings)  # torch is there, or ModelError saying how to install it
    from server.pipeline.torch_backend.text import load_text_matcher

    return load_text_matcher(Path(settings.clip_dir), device)


def verify_checkpoints(settings: ModelSettings) -> list[tuple[str, Path | None, str | None]]:
    """(role, directory, None when it loads and has the interface its stage expects, else the one-line
    error) for each checkpoint the settings use: dino and sam with `backend: torch`, clip when
    `clip_dir` is set."""
    from server.pipeline.describe import Describer
    from server.pipeline.segment import Segmenter

    checks = []
    if settings.backend == "torch":
        checks += [
            ("dino", settings.dino_dir, lambda: Describer(dino_model(settings))),
            ("sam", settings.sam_dir, lambda: Segmenter(*sam_models(settings))),
        ]
    if settings.clip_dir is not None:
        checks.append(("clip", settings.clip_dir, lambda: text_matcher(settings)))
    out: list[tuple[str, Path | None, str | None]] = []
    for role, path, load in checks:
        try:
            load()
        except ModelError as exc:
            out.append((role, path, str(exc)))
        else:
            out.append((role, path, None))
    return out


def check_descriptor_dim(dim: int, path: Path) -> None:
    """ModelError unless a DINOv2's features are the tracker's 384-d descriptors (ViT-S/14)."""
    from server.pipeline.detect import DESCRIPTOR_DIM

    if dim != DESCRIPTOR_DIM:
        raise ModelError(
            f"models.dino_dir = {path}: a DINOv2 of width {dim}; the tracker's descriptors are "
            f"{DESCRIPTOR_DIM}-d (ViT-S/14, e.g. facebook/dinov2-small)"
        )


def dino_specs(dim: int) -> tuple[list[TensorSpec], list[TensorSpec]]:
    return [TensorSpec("pixel_values", (1, 3, "height", "width"), FLOAT)], [
        TensorSpec("tokens", (1, "tokens", dim), FLOAT)
    ]


def sam_specs(config: object) -> tuple[list[TensorSpec], ...]:
    """(encoder inputs, encoder outputs, decoder inputs, decoder outputs) of a SamConfig's checkpoint."""
    vision = config.vision_config  # type: ignore[attr-defined]
    side = int(vision.image_size)
    grid = side // int(vision.patch_size)
    ch = int(vision.output_channels)
    enc_in = [TensorSpec("input", (1, 3, side, side), FLOAT)]
    enc_out = [TensorSpec("image_embeddings", (1, ch, grid, grid), FLOAT)]
    dec_in = [
        TensorSpec("image_embeddings", (1, ch, grid, grid), FLOAT),
        TensorSpec("point_coords", (1, "points", 2), FLOAT),
        TensorSpec("point_labels", (1, "points"), FLOAT),
        TensorSpec("mask_input", (1, 1, 4 * grid, 4 * grid), FLOAT),
        TensorSpec("has_mask_input", (1,), FLOAT),
        TensorSpec("orig_im_size", (2,), FLOAT),
    ]
    dec_out = [
        TensorSpec("masks", (1, 1, "height", "width"), FLOAT),
        TensorSpec("iou_predictions", (1, 1), FLOAT),
        TensorSpec("low_res_masks", (1, 1, 4 * grid, 4 * grid), FLOAT),
    ]
    return enc_in, enc_out, dec_in, dec_out
