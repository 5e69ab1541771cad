"""What the detector answers: a query's or region's encoding, and a found object region.

Pixels: XYXY boxes and HxW masks on the frame (a template's object mask on the template picture).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from server.pipeline.types import Box, Mask


@dataclass(frozen=True)
class QueryEncoding:
    """What a query or a region becomes.

    Attributes:
        descriptor: (384,) float32, unit L2 norm (mask-pooled DINO features; templates: the mean of
            `scales`).
        mask: frame-size mask for click/box/region encodings, None for templates.
        box: tight XYXY pixel box of `mask`, None for templates.
        score: SAM's predicted IoU of the mask (1.0 for templates; 0.0 when a box had to stand in for an
            empty mask).
        scales: templates: (S, 384) unit rows, the picture described at each of the template sides;
            None otherwise.
        object_mask: templates: the chosen object mask, HxW bool in template pixels (None when the whole
            picture was pooled, and for other queries); template_match restricts keypoints to it.
    """

    descriptor: np.ndarray
    mask: Mask | None
    box: Box | None
    score: float
    scales: np.ndarray | None = None
    object_mask: np.ndarray | None = None

    def queries(self) -> np.ndarray:
        """(K, 384) unit rows to detect with: a template's scales, else the descriptor alone."""
        return self.scales if self.scales is not None else self.descriptor[None, :]


@dataclass(frozen=True)
class Detection:
    """One found object region.

    Attributes:
        box: tight XYXY pixel box of `mask`.
        mask: the region (frame pixels); mask.score is SAM's predicted IoU.
        score: cosine similarity of the region's pooled descriptor to the query it was assigned to.
        query_index: which query (row of `descriptors`) the region took.
        runner_up: best similarity to that query among the other candidate regions, None if none.
    """

    box: Box
    mask: Mask
    score: float
    query_index: int
    runner_up: float | None
