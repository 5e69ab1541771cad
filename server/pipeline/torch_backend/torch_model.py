"""A torch module as a pipeline model: the `name`, `inputs`, `outputs` and `run` of runtime.OnnxModel, so
that the Describer and the Segmenter run a checkpoint as they run an ONNX file."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from server.pipeline.errors import ModelError, first_line
from server.pipeline.runtime import TensorSpec


class TorchModel:
    """Runs `module` on `device` under inference mode, numpy in and numpy (float32) out.

    Args:
        name: what errors and logs call it (the checkpoint directory and the part, e.g. "sam:decoder").
        module: forward(*inputs) in the order of `inputs`, returning one tensor or a tuple in `outputs` order.
        inputs / outputs: the interface it has (names, shapes with None for dynamic axes, dtypes).
        device: "cpu" or "cuda".
    """

    def __init__(
        self,
        name: str,
        module: nn.Module,
        inputs: Sequence[TensorSpec],
        outputs: Sequence[TensorSpec],
        device: str,
    ) -> None:
        self._name = name
        self.module = module.eval().to(device)
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)
        self.device = device

    @property
    def name(self) -> str:
        return self._name

    def run(self, feeds: Mapping[str, np.ndarray], outputs: Sequence[str] | None = None) -> list[np.ndarray]:
        """One forward pass. Raises ModelError on a missing input or a failure inside torch."""
        try:
            args = [
                torch.from_numpy(np.ascontiguousarray(feeds[s.name])).to(self.device) for s in self.inputs
            ]
        except KeyError as exc:
            raise ModelError(f"{self._name}: missing input {exc}") from None
        try:
            with torch.inference_mode():
                result = self.module(*args)
        except (RuntimeError, ValueError, IndexError) as exc:
            raise ModelError(f"{self._name} failed to run: {first_line(exc)}") from None
        tensors = result if isinstance(result, tuple) else (result,)
        named = {s.name: t for s, t in zip(self.outputs, tensors, strict=True)}
        pick = [s.name for s in self.outputs] if outputs is None else list(outputs)
        return [named[n].detach().float().cpu().numpy() for n in pick]
