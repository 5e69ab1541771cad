"""The models' settings (the `models` section of server.settings.Settings): owned by the pipeline that runs
them, composed into the app's settings by server/settings.py."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class ModelSettings(BaseModel):
    """Where the model files live and how they run. Empty paths mean the embedded defaults in the cache dir.

    cache_dir: None -> env TAR_GCS_MODELS_DIR, else the user cache dir / tar-gcs / models.
    threads: onnxruntime intra-op threads of each model; None (default) -> the machine's cores less one (at
        least 1), so that the fast path (tracker, frame reader, setpoints) always has a core of its own.
    dino_short_side_px: DINO input short side (multiple of 14; 336 -> 448x336 for 640x480, 32x24 patches).
    precision: "int8" (default) runs the installed int8 copies of the DINO and SAM image encoders, "fp32"
        the float32 originals; user files (the *_path settings) run as they are.
    process: a tracking session (the GCS's, `tar-gcs track`'s) runs the models in a process of their own
        (server/pipeline/model_process.py), so that a model job never holds the interpreter lock the fast
        path needs; False runs them on the session's worker thread, in one process.
    backend: "onnx" (default) runs the ONNX files above with onnxruntime; "torch" runs DINOv2 and SAM
        checkpoints in the Hugging Face layout (`dino_dir`, `sam_dir`) with torch (the optional extra
        `pip install -e ".[torch]"`, server/pipeline/torch_backend/).
    device: where torch runs: "auto" (CUDA when torch sees a GPU, else the CPU), "cpu" or "cuda".
    clip_dir, dino_dir, sam_dir: directories that `save_pretrained` wrote (config.json, model.safetensors;
        for CLIP also the tokenizer files), loaded offline. clip_dir enables text queries (with either
        backend); dino_dir and sam_dir are what the torch backend runs.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    cache_dir: Path | None = None
    dino_path: Path | None = None
    sam_encoder_path: Path | None = None
    sam_decoder_path: Path | None = None
    threads: int | None = Field(default=None, ge=1, le=64)
    # How much nicer than the fast path the model threads run (Linux; server/pipeline/priority.py). Off by
    # default: measured (benchmarks/bench_load.py, docs/benchmarks.md), +5 did not raise the fast path's rate
    # (30 fps either way) and made model jobs 1.5x slower alone and 10x slower beside other busy programs.
    nice: int = Field(default=0, ge=0, le=19)
    dino_short_side_px: int = Field(default=336, ge=112, le=1008, multiple_of=14)
    precision: Literal["int8", "fp32"] = "int8"
    process: bool = True
    backend: Literal["onnx", "torch"] = "onnx"
    device: Literal["auto", "cpu", "cuda"] = "auto"
    clip_dir: Path | None = None
    dino_dir: Path | None = None
    sam_dir: Path | None = None
