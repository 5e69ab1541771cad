"""Text queries with CLIP (FAn's way): the text's embedding against CLIP embeddings of SAM regions' crops.

A region is the named object when CLIP, asked to choose between the operator's words and a few words for
what a region usually is instead (NEGATIVE_PROMPTS: ground, wall, sky...), gives the words a probability
>= `accept` (default 0.5: more likely the named object than everything else together). The region with
the highest such probability is the answer; when none reaches `accept`, there is no answer (never the
region that merely scores best).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from server.pipeline.describe import unit
from server.pipeline.errors import ModelError, first_line
from server.pipeline.types import Text

# What a region of a drone's or a hand-held camera's picture is when it is not the named object: the
# alternatives of CLIP's zero-shot choice. Words for scene stuff, not objects, so that any object the
# operator names competes only with the background it stands on.
NEGATIVE_PROMPTS = (
    "the ground",
    "grass",
    "a road",
    "a floor",
    "a wall",
    "the sky",
    "a shadow",
    "a blurry background",
)
PROMPT = "a photo of {}"
OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)  # CLIP's own normalisation, when the directory has none
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)


@dataclass(frozen=True)
class TextScores:
    """CLIP's answer for one text over the regions of one frame.

    Attributes:
        probabilities: (M,) P(the text | region crop) against NEGATIVE_PROMPTS, 0..1.
        best: index of the most probable region, or None when no region reaches `accept`.
    """

    probabilities: np.ndarray
    best: int | None


class TextMatcher:
    """A CLIP checkpoint's text and image towers.

    Args:
        model: a transformers CLIPModel (eval, on `device`).
        tokenizer: its tokenizer (a transformers tokenizer called with a list of strings).
        image_size: the vision tower's input side, px.
        mean / std: the image normalisation (RGB, 0..1 scale).
        device: "cpu" or "cuda".
        accept: the probability a region needs to be the answer.
    """

    def __init__(
        self,
        model: Any,
        tokenizer: Any,
        *,
        image_size: int,
        mean: tuple[float, ...] = OPENAI_MEAN,
        std: tuple[float, ...] = OPENAI_STD,
        device: str = "cpu",
        accept: float = 0.5,
        name: str = "clip",
    ) -> None:
        self.model = model
        self.tokenizer = tokenizer
        self.image_size = int(image_size)
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        self.device = device
        self.accept = float(accept)
        self.name = name
        self._negatives: np.ndarray | None = None

    def text_features(self, texts: list[str]) -> np.ndarray:
        """(N, D) unit CLIP embeddings of `texts`."""
        max_len = int(getattr(self.model.config.text_config, "max_position_embeddings", 77))
        tok = self.tokenizer(texts, padding=True, truncation=True, max_length=max_len, return_tensors="pt")
        with torch.inference_mode():
            out = self.model.text_model(input_ids=tok["input_ids"].to(self.device),
                                        attention_mask=tok["attention_mask"].to(self.device))  # fmt: skip
            feats = self.model.text_projection(out.pooler_output)
        return unit(feats.float().cpu().numpy())

    def image_features(self, crops: list[np.ndarray]) -> np.ndarray:
        """(M, D) unit CLIP embeddings of HxWx3 uint8 RGB crops (each padded square, then resized)."""
        if not crops:
            return np.zeros((0, int(self.model.config.projection_dim)), np.float32)
        x = np.stack([self._pixels(c) for c in crops])
        with torch.inference_mode():
            out = self.model.vision_model(pixel_values=torch.from_numpy(x).to(self.device))
            feats = self.model.visual_projection(out.pooler_output)
        return unit(feats.float().cpu().numpy())

    def score(self, text: str, crops: list[np.ndarray]) -> TextScores:
        """How probably each crop shows `text` (module docstring: the rule)."""
        query_text = Text(text)
        query_text.validate()
        words = query_text.words()
        if self._negatives is None:
            self._negatives = self.text_features([PROMPT.format(n) for n in NEGATIVE_PROMPTS])
        query = self.text_features([PROMPT.format(words)])
        images = self.image_features(crops)
        if images.shape[0] == 0:
            return TextScores(np.zeros(0, np.float32), None)
        scale = float(self.model.logit_scale.exp().item())
        logits = scale * images @ np.concatenate([query, self._negatives]).T  # (M, 1 + negatives)
        logits -= logits.max(axis=1, keepdims=True)
        p = np.exp(logits)
        prob = (p[:, 0] / p.sum(axis=1)).astype(np.float32)
        best = int(np.argmax(prob))
        return TextScores(prob, best if prob[best] >= self.accept else None)

    def _pixels(self, rgb: np.ndarray) -> np.ndarray:
        h, w = rgb.shape[:2]
        side = max(h, w)
        square = np.empty((side, side, 3), np.uint8)
        square[:] = (self.mean * 255).astype(np.uint8)
        square[(side - h) // 2 : (side - h) // 2 + h, (side - w) // 2 : (side - w) // 2 + w] = rgb
        interp = cv2.INTER_AREA if side > self.image_size else cv2.INTER_CUBIC
        x = (
            cv2.resize(square, (self.image_size, self.image_size), interpolation=interp).astype(np.float32)
            / 255.0
        )
        return ((x - self.mean) / self.std).transpose(2, 0, 1).astype(np.float32)


def load_text_matcher(path: Path, device: str) -> TextMatcher:
    """The CLIP checkpoint in `path` (models.clip_dir) with its tokenizer. Raises ModelError naming the
    setting when the directory, its model type or its tokenizer files are wrong."""
    from server.pipeline.torch_backend.checkpoints import load_pretrained

    path = Path(path).expanduser()
    model = load_pretrained(path, "clip_dir", device)
    where = f"models.clip_dir = {path}"
    # Without these files transformers builds an empty tokenizer without a word of warning, and every text
    # becomes the same unknown tokens.
    if not (path / "tokenizer.json").is_file() and not all(
        (path / f).is_file() for f in ("vocab.json", "merges.txt")
    ):
        raise ModelError(f"{where} has no tokenizer files (tokenizer.json, or vocab.json + merges.txt)")
    import transformers

    try:
        tokenizer = transformers.AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except Exception as exc:  # tokenizers raise many kinds for missing or broken files
        why = first_line(exc)
        raise ModelError(f"{where}: no usable tokenizer files beside the weights ({why})") from None
    text = model.config.text_config
    if not 3 <= len(tokenizer) <= int(text.vocab_size):
        raise ModelError(
            f"{where}: its tokenizer has {len(tokenizer)} tokens, its text model {text.vocab_size}"
        )
    # CLIP pools the text at its end-of-text token (or, for configs that say 2, at the highest id).
    if int(text.eos_token_id) != 2 and tokenizer.eos_token_id != int(text.eos_token_id):
        raise ModelError(
            f"{where}: the tokenizer's end-of-text id {tokenizer.eos_token_id} is not the text model's "
            f"{text.eos_token_id}"
        )
    mean, std, size = OPENAI_MEAN, OPENAI_STD, int(model.config.vision_config.image_size)
    pre = path / "preprocessor_config.json"
    if pre.is_file():
        try:
            conf = json.loads(pre.read_text())
            mean, std = tuple(conf.get("image_mean", mean)), tuple(conf.get("image_std", std))
        except (OSError, ValueError) as exc:
            raise ModelError(
                f"models.clip_dir = {path}: preprocessor_config.json is unreadable ({exc})"
            ) from None
    return TextMatcher(model, tokenizer, image_size=size, mean=mean, std=std, device=device, name=str(path))
