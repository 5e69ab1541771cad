"""A text query on one frame: SAM's regions of the whole frame, each crop scored by CLIP against the text
(server/pipeline/torch_backend/text.py states the rule), the most probable region as the object or none.
Nothing here imports torch: the scorer comes from the caller.

The answer is encoded as a click's object is (its mask pooled over DINO's features), so a text query is
tracked, checked and re-detected as any other once found.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from server.pipeline.encodings import QueryEncoding
from server.pipeline.errors import QueryError, UnsupportedQueryError
from server.pipeline.types import Frame, Mask, Text

log = logging.getLogger(__name__)
TEXT_UNSUPPORTED = (
    "text queries need a CLIP checkpoint: set models.clip_dir to a Hugging Face CLIP directory "
    '(and install the torch extra: pip install -e ".[torch]"); none ships with the station'
)


def require_text_backend(clip_dir: object) -> None:
    """UnsupportedQueryError (TEXT_UNSUPPORTED) unless a CLIP checkpoint is configured (`models.clip_dir`):
    said where a text query is given, before any model loads."""
    if clip_dir is None:
        raise UnsupportedQueryError(TEXT_UNSUPPORTED)


CROP_GROW = 0.1  # a region's crop: its box grown by this fraction of its size on each side (some context)


class TextNotFoundError(QueryError):
    """No region of the frame is the named object (a result for `detect`, a failed acquisition for a
    session). `probability` is the best region's, 0 when SAM proposed none."""

    def __init__(self, message: str, probability: float) -> None:
        super().__init__(message)
        self.probability = float(probability)


class TextScorer(Protocol):
    """What a text query needs of CLIP (torch_backend.text.TextMatcher provides it)."""

    accept: float

    def score(self, text: str, crops: list[np.ndarray]) -> Any: ...


def encode_text(
    frame: Frame,
    query: Text,
    regions: list[Mask],
    scorer: TextScorer,
    pool: Any,
    between: Callable[[], None] | None = None,
) -> QueryEncoding:
    """The region of `regions` (frame-size masks) that CLIP finds to be `query.text`.

    Args:
        frame: the frame the regions are on.
        query: the operator's words.
        regions: candidate object masks (the detector's whole-frame SAM proposals).
        scorer: CLIP (score(text, crops) -> probabilities, best).
        pool: mask (HxW bool) -> (384,) DINO descriptor on `frame`.
        between: called before CLIP and before the pooling (the stages after SAM's regions): a cancelled
            job's checkpoint raises there, so a new query need not wait for CLIP and DINO.

    Returns:
        QueryEncoding of the region: descriptor, mask, box, score = CLIP's probability (0..1).

    Raises:
        TextNotFoundError: no region reaches the scorer's `accept` probability.
    """
    tick = between or (lambda: None)
    tick()
    boxed = [(m, b) for m in regions if (b := m.box()) is not None]
    crops = [region_crop(frame.image, b.as_tuple()) for _, b in boxed]
    scores = scorer.score(query.text, crops)
    p = np.asarray(scores.probabilities, np.float32)
    top = float(p.max()) if p.size else 0.0
    log.debug(
        "text %r on frame %d: %d regions, best probability %.2f", query.text, frame.index, len(crops), top
    )
    if scores.best is None:
        raise TextNotFoundError(
            f"no region of frame {frame.index} looks like {query.text!r} "
            f"(best of {len(crops)} regions: probability {top:.2f} < {scorer.accept:.2f})",
            top,
        )
    mask, box = boxed[scores.best]
    tick()
    return QueryEncoding(pool(mask.mask), Mask(mask.mask, float(p[scores.best])), box, float(p[scores.best]))


def region_crop(image: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """The XYXY px box grown by CROP_GROW on each side, clipped to the HxWx3 image (at least 1x1)."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box
    gx, gy = CROP_GROW * (x1 - x0), CROP_GROW * (y1 - y0)
    a, b = int(max(0, np.floor(x0 - gx))), int(max(0, np.floor(y0 - gy)))
    c, d = int(min(w, np.ceil(x1 + gx))), int(min(h, np.ceil(y1 + gy)))
    return image[b : max(d, b + 1), a : max(c, a + 1)]
