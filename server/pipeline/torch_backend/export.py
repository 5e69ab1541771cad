"""`tar-gcs models export`: a Hugging Face DINOv2 or SAM checkpoint written as the ONNX files the default
(onnxruntime) path runs, each checked against torch on the same inputs before it is kept.

DINOv2 -> `dinov2_tokens.onnx` (input `pixel_values` (1,3,H,W), H and W dynamic; output `tokens`, the
residual stream after the same block the embedded file is cut at, modules.dino_tap). SAM ->
`sam_encoder.onnx` and `sam_decoder.onnx` (SAM's ONNX interfaces, modules.py). Use them through
`models.dino_path`, `models.sam_encoder_path`, `models.sam_decoder_path`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from server.pipeline.errors import ModelError, first_line
from server.pipeline.segment import DECODER_INPUTS
from server.pipeline.torch_backend.checkpoints import MODEL_TYPES, load_pretrained
from server.pipeline.torch_backend.modules import DinoTokens, SamImageEncoder, SamPromptDecoder

ATOL = 1e-4  # an exported graph agrees with torch when |onnx - torch| <= ATOL + RTOL * |torch| everywhere
RTOL = 1e-4
OPSET = 17
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Exported:
    """One written ONNX file and how well it agrees with torch.

    Attributes:
        path: the file.
        setting: the `models.*` setting that uses it.
        max_abs_diff: largest |onnx - torch| over the checked outputs and inputs.
        checked: the input shapes it was compared on (one line).
    """

    path: Path
    setting: str
    max_abs_diff: float
    checked: str


def export_checkpoint(src: Path, out: Path, progress: Progress = print) -> list[Exported]:
    """Export the checkpoint directory `src` (DINOv2 or SAM) into `out` and verify each file.

    Raises:
        ModelError: not a DINOv2 or SAM directory, the export failed, or a file disagrees with torch (it is
            then removed: nothing unverified is left to load).
    """
    src, out = Path(src).expanduser(), Path(out).expanduser()
    kind = _kind(src)
    setting = next((k for k, kinds in MODEL_TYPES.items() if kind in kinds and k != "clip_dir"), None)
    if setting is None:
        raise ModelError(
            f"{src} holds a {kind!r} checkpoint: export takes DINOv2 or SAM "
            "(CLIP has no ONNX path here; it runs with torch through models.clip_dir)"
        )
    model = load_pretrained(src, setting, "cpu")  # checks the directory as its setting would (model_type)
    out.mkdir(parents=True, exist_ok=True)
    progress(f"{src}: a {kind} checkpoint")
    if setting == "dino_dir":
        from server.pipeline.torch_backend.load import check_descriptor_dim

        module = DinoTokens(model)
        check_descriptor_dim(module.dim, src)
        return [_export_dino(module, out, progress)]
    return _export_sam(model, out, progress)


def _kind(src: Path) -> str:
    """config.json's model type of `src`, or ModelError saying why there is none."""
    import json

    try:
        return str(json.loads((src / "config.json").read_text()).get("model_type"))
    except (OSError, ValueError, AttributeError) as exc:
        raise ModelError(f"{src}: not a Hugging Face checkpoint directory (config.json: {exc})") from None


def _export_dino(module: DinoTokens, out: Path, progress: Progress) -> Exported:
    path = out / "dinov2_tokens.onnx"
    progress(f"exporting DINOv2 (tokens after block {module.tap}) -> {path}")
    _export(
        module,
        (torch.zeros(1, 3, 224, 224),),
        path,
        ["pixel_values"],
        ["tokens"],
        {"pixel_values": {2: "height", 3: "width"}, "tokens": {1: "tokens"}},
    )
    rng = np.random.default_rng(0)
    feeds = [
        {"pixel_values": rng.standard_normal((1, 3, h, w)).astype(np.float32)}
        for h, w in ((224, 224), (336, 448))
    ]
    return _verify(module, path, feeds, "dino_path", progress)


def _export_sam(model: object, out: Path, progress: Progress) -> list[Exported]:
    enc, dec = SamImageEncoder(model), SamPromptDecoder(model)
    side = int(model.config.vision_config.image_size)  # type: ignore[attr-defined]
    enc_path, dec_path = out / "sam_encoder.onnx", out / "sam_decoder.onnx"
    progress(f"exporting the SAM image encoder -> {enc_path}")
    _export(enc, (torch.zeros(1, 3, side, side),), enc_path, ["input"], ["image_embeddings"], None)
    rng = np.random.default_rng(0)
    done = [
        _verify(
            enc,
            enc_path,
            [{"input": rng.standard_normal((1, 3, side, side)).astype(np.float32)}],
            "sam_encoder_path",
            progress,
        )
    ]
    with torch.inference_mode():
        emb = enc(torch.from_numpy(rng.standard_normal((1, 3, side, side)).astype(np.float32))).numpy()
    names = list(DECODER_INPUTS)  # SAM's ONNX decoder inputs, in the order SamPromptDecoder takes them
    grid = 4 * emb.shape[-1]

    def prompt(n: int, hw: tuple[int, int]) -> dict[str, np.ndarray]:
        labels = np.array([[1] + [0] * (n - 2) + [-1]], np.float32)  # a click, background points, a pad
        return {
            "image_embeddings": emb,
            "point_coords": rng.uniform(0, side, (1, n, 2)).astype(np.float32),
            "point_labels": labels,
            "mask_input": np.zeros((1, 1, grid, grid), np.float32),
            "has_mask_input": np.zeros(1, np.float32),
            "orig_im_size": np.array(hw, np.float32),
        }

    progress(f"exporting the SAM prompt decoder -> {dec_path}")
    example = prompt(2, (480, 640))
    _export(
        dec,
        tuple(torch.from_numpy(example[n]) for n in names),
        dec_path,
        names,
        ["masks", "iou_predictions", "low_res_masks"],
        {"point_coords": {1: "points"}, "point_labels": {1: "points"}, "masks": {2: "height", 3: "width"}},
    )
    done.append(
        _verify(dec, dec_path, [prompt(2, (480, 640)), prompt(4, (300, 500))], "sam_decoder_path", progress)
    )
    return done


def _export(
    module: torch.nn.Module,
    args: tuple,
    path: Path,
    inputs: list[str],
    outputs: list[str],
    dynamic: dict | None,
) -> None:
    try:
        with torch.inference_mode(False), torch.no_grad():
            torch.onnx.export(
                module.eval(),
                args,
                str(path),
                input_names=inputs,
                output_names=outputs,
                dynamic_axes=dynamic,
                opset_version=OPSET,
                dynamo=False,
                do_constant_folding=True,
            )
    except Exception as exc:  # the exporter raises many kinds; the checkpoint's name goes with each
        path.unlink(missing_ok=True)
        raise ModelError(f"exporting {path.name} failed: {first_line(exc)}") from None


def _verify(
    module: torch.nn.Module, path: Path, feeds: list[dict[str, np.ndarray]], setting: str, progress: Progress
) -> Exported:
    """Run torch and onnxruntime on each feed; keep the file only when every output agrees."""
    import onnxruntime as ort

    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own kinds for a graph it cannot run
        path.unlink(missing_ok=True)
        raise ModelError(
            f"{path.name}: onnxruntime cannot load the exported graph ({first_line(exc)})"
        ) from None
    worst, shapes = 0.0, []
    for feed in feeds:
        with torch.inference_mode():
            ref = module(*(torch.from_numpy(v) for v in feed.values()))
        ref = ref if isinstance(ref, tuple) else (ref,)
        got = sess.run(None, feed)
        for r, g in zip(ref, got, strict=True):
            r = r.float().numpy()
            if r.shape != g.shape:
                path.unlink(missing_ok=True)
                raise ModelError(f"{path.name}: onnxruntime gave shape {g.shape}, torch {r.shape}")
            worst = max(worst, float(np.max(np.abs(r - g))) if r.size else 0.0)
            if not np.allclose(g, r, atol=ATOL, rtol=RTOL):
                path.unlink(missing_ok=True)
                raise ModelError(
                    f"{path.name} disagrees with torch (max |diff| {worst:.2e} > {ATOL:g} + {RTOL:g}|x|)"
                )
        shapes.append("x".join(str(d) for d in next(iter(feed.values())).shape))
    progress(f"  {path.name}: agrees with torch, max |diff| {worst:.2e} on {', '.join(shapes)}")
    return Exported(path, setting, worst, ", ".join(shapes))
