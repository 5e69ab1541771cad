"""Hugging Face DINOv2 and SAM checkpoints as torch modules with the embedded ONNX graphs' interfaces.

The pipeline's Describer and Segmenter (describe.py, segment.py) take these unchanged, and export.py writes
them as ONNX files of the same interface:
- DinoTokens: `pixel_values` (1,3,H,W) ImageNet-normalised RGB, H and W multiples of 14 -> `tokens`
  (1, 1+registers+h*w, D), the residual stream after block `tap` (before the final norm);
- SamImageEncoder: `input` (1,3,1024,1024) SAM-normalised, long side resized to 1024 and zero-padded ->
  `image_embeddings` (1,256,64,64);
- SamPromptDecoder: SAM's ONNX decoder inputs (`image_embeddings`, `point_coords` (1,N,2) in the 1024 px
  frame, `point_labels` (1,N): 1 fg, 0 bg, 2/3 box corners, -1 padding, `mask_input` (1,1,256,256),
  `has_mask_input` (1,), `orig_im_size` (2,) h, w px) -> `masks` (1,1,h,w) logits at the original size,
  `iou_predictions` (1,1), `low_res_masks` (1,1,256,256): the one mask SAM's ONNX export chooses
  (SamPromptDecoder.forward says how), as the embedded decoder does.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812  (torch's own convention)
from torch import nn

# DINOv2's patch features are read after three quarters of its blocks (block 9 of ViT-S/14's 12), as from
# the embedded ONNX file: there they tell an object from its background better than the final layer's
# (server/pipeline/models.py says what was measured). Other depths keep the same fraction.
DINO_TAP_FRACTION = 0.75
SAM_SIDE_PX = 1024
SAM_LOW_RES_PX = 256


def dino_tap(num_layers: int) -> int:
    """How many of a DINOv2's `num_layers` blocks run before its patch tokens are read (at least 1)."""
    return max(1, min(num_layers, round(DINO_TAP_FRACTION * num_layers)))


class DinoTokens(nn.Module):
    """The first `tap` blocks of a transformers Dinov2Model."""

    def __init__(self, model: Any, tap: int | None = None) -> None:
        super().__init__()
        layers = list(model.encoder.layer)
        self.tap = dino_tap(len(layers)) if tap is None else int(tap)
        self.embeddings = model.embeddings
        self.blocks = nn.ModuleList(layers[: self.tap])
        self.dim = int(model.config.hidden_size)

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        h = self.embeddings(pixel_values)
        for block in self.blocks:
            out = block(h)
            h = out[0] if isinstance(out, tuple) else out
        return h


class SamImageEncoder(nn.Module):
    """A transformers SamModel's vision encoder (ViT + neck)."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.vision = model.vision_encoder

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        out = self.vision(image)
        return out.last_hidden_state if hasattr(out, "last_hidden_state") else out[0]


class SamPromptDecoder(nn.Module):
    """A transformers SamModel's prompt encoder + mask decoder behind SAM's ONNX decoder interface."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.prompt = model.prompt_encoder
        self.decoder = model.mask_decoder
        self.pe = model.shared_image_embedding
        self.register_buffer("image_pe", model.get_image_wide_positional_embeddings().detach().clone())
        self.register_buffer("reweight", torch.tensor([[1000.0, 0.0, 0.0, 0.0]]))  # select_masks' weights

    def forward(
        self,
        image_embeddings: torch.Tensor,
        point_coords: torch.Tensor,
        point_labels: torch.Tensor,
        mask_input: torch.Tensor,
        has_mask_input: torch.Tensor,
        orig_im_size: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        sparse = self._points(point_coords, point_labels)
        has = has_mask_input.reshape(1, 1, 1, 1).to(image_embeddings.dtype)
        no_mask = self.prompt.no_mask_embed.weight.reshape(1, -1, 1, 1)
        if torch.jit.is_tracing() or bool(has_mask_input.any()):  # an exported graph takes either
            dense = has * self.prompt.mask_embed(mask_input) + (1.0 - has) * no_mask
        else:  # no mask prompt: skip embedding an empty one (eager runs only)
            dense = no_mask.expand(-1, -1, *image_embeddings.shape[-2:])

        def decode(multimask: bool) -> tuple[torch.Tensor, torch.Tensor]:
            masks, iou = self.decoder(
                image_embeddings=image_embeddings,
                image_positional_embeddings=self.image_pe,
                sparse_prompt_embeddings=sparse,
                dense_prompt_embeddings=dense,
                multimask_output=multimask,
            )[:2]
            return masks[:, 0], iou[:, 0]  # one prompt set: (1, M, 256, 256), (1, M)

        # SAM's own rule (its ONNX export's select_masks): up to 2 prompt points (a click and its padding, or
        # a box's corners) take the best of the 3 multimask outputs, more points the single-mask output.
        if torch.jit.is_tracing():  # both, chosen in the graph: the number of points is a dynamic axis
            (one, one_iou), (three, three_iou) = decode(False), decode(True)
            n = (point_labels * 0.0 + 1.0).sum(dim=1)  # (1,) the number of points, as a tensor
            score = torch.cat([one_iou, three_iou], dim=1) + (n[:, None] - 2.5) * self.reweight
            masks, best = torch.cat([one, three], dim=1), torch.argmax(score, dim=1)
            iou = torch.cat([one_iou, three_iou], dim=1)
        else:
            masks, iou = decode(point_coords.shape[1] <= 2)
            best = torch.argmax(iou, dim=1)
        low = torch.gather(masks, 1, best[:, None, None, None].expand(-1, 1, *masks.shape[2:]))
        return self._to_original(low, orig_im_size), torch.gather(iou, 1, best[:, None]), low

    def _points(self, coords: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """(1,N,2) px in the 1024 frame, (1,N) labels -> (1,1,N,C) sparse prompt embeddings."""
        xy = ((coords + 0.5) / SAM_SIDE_PX)[:, None]  # pixel centres, in [0, 1]
        emb = self.pe(xy)
        lab = labels[:, None, :, None]
        emb = torch.where(lab == -1, self.prompt.not_a_point_embed.weight, emb)
        for k, table in enumerate(self.prompt.point_embed):
            emb = emb + (lab == k).to(emb.dtype) * table.weight
        return emb

    @staticmethod
    def _to_original(low: torch.Tensor, orig_im_size: torch.Tensor) -> torch.Tensor:
        """Low-res logits -> the 1024 frame -> its unpadded part -> the original h x w."""
        up = F.interpolate(low, (SAM_SIDE_PX, SAM_SIDE_PX), mode="bilinear", align_corners=False)
        size = orig_im_size.to(torch.int64)
        scaled = torch.floor(size.to(torch.float32) * (SAM_SIDE_PX / torch.max(size)) + 0.5).to(torch.int64)
        up = up[..., : scaled[0], : scaled[1]]
        return F.interpolate(up, size=(size[0], size[1]), mode="bilinear", align_corners=False)
