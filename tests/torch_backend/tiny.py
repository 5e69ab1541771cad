"""Tiny random-weight checkpoints in the Hugging Face layout (what `save_pretrained` writes), made offline.

They prove the wiring (loading, shapes, the text path, export), not the quality: random weights find
nothing in particular.
"""

from __future__ import annotations

from pathlib import Path


# Byte-level BPE's 256 visible byte characters (GPT-2's table): with each as a token and as an end-of-word
# token, any text tokenises without merges.
def _byte_chars() -> list[str]:
    bs = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    cs, n = bs[:], 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return [chr(c) for c in cs]


def make_clip(path: Path, *, seed: int = 0, logit_scale: float | None = None) -> Path:
    """A CLIP with a byte-level tokenizer. `logit_scale` is the log of CLIP's logit scale: -30 makes every
    text equally likely for every image (then nothing is ever the named object: 1 in 1 + negatives)."""
    import torch
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    torch.manual_seed(seed)
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for ch in _byte_chars():
        vocab.setdefault(ch, len(vocab))
        vocab.setdefault(ch + "</w>", len(vocab))
    tok = CLIPTokenizer(vocab=vocab, merges=[])
    text = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
            "vocab_size": len(vocab), "max_position_embeddings": 32, "bos_token_id": 0, "eos_token_id": 1,
            "pad_token_id": 1}  # fmt: skip
    vision = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
              "image_size": 32, "patch_size": 8}  # fmt: skip
    model = CLIPModel(CLIPConfig(text_config=text, vision_config=vision, projection_dim=16))
    if logit_scale is not None:
        with torch.no_grad():
            model.logit_scale.fill_(logit_scale)
    model.save_pretrained(path)
    tok.save_pretrained(path)
    return path


def make_dino(path: Path, *, seed: int = 0, layers: int = 4, width: int = 384, half: bool = False) -> Path:
    """A DINOv2 with 14 px patches; width 384 is the tracker's descriptor size (ViT-S/14's)."""
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(seed)
    config = Dinov2Config(
        hidden_size=width,
        num_hidden_layers=layers,
        num_attention_heads=6,
        intermediate_size=2 * width,
        patch_size=14,
    )
    if half:
        Dinov2Model(config).half().save_pretrained(path)
        return path
    Dinov2Model(config).save_pretrained(path)
    return path


def make_sam(path: Path, *, seed: int = 0) -> Path:
    """SAM at the real interface sizes (1024 px input, 256 x 64 x 64 embeddings), a 2-block ViT, width 32."""
    import torch
    from transformers import SamConfig, SamModel

    torch.manual_seed(seed)
    vision = {"hidden_size": 32, "num_hidden_layers": 2, "num_attention_heads": 2, "mlp_dim": 64,
              "output_channels": 256, "global_attn_indexes": [1], "window_size": 8}  # fmt: skip
    decoder = {"mlp_dim": 64, "num_hidden_layers": 1, "iou_head_hidden_dim": 32}
    model = SamModel(SamConfig(vision_config=vision, mask_decoder_config=decoder))
    # Random weights predict arbitrary mask qualities, and the whole-frame grid keeps only masks it is sure
    # of: this decoder is made sure of every mask (predicted IoU 1), so that the grid yields regions.
    head = model.mask_decoder.iou_prediction_head.proj_out
    with torch.no_grad():
        for p in model.parameters():  # transformers initialises some convolutions near 0 (~1e-10)
            if p.dim() > 1 and float(p.abs().max()) < 1e-6:
                p.normal_(0.0, 0.05)
        head.weight.zero_()
        head.bias.fill_(1.0)
    model.save_pretrained(path)
    return path
