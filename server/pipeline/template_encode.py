"""A template picture's query: its dominant object described at several sizes.

Pixels: the template picture's own (HxW); descriptors (384,) unit rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.pipeline.describe import round_to_patch, unit
from server.pipeline.encodings import QueryEncoding
from server.pipeline.types import Box, Mask, Template

# Long sides (px) at which a template is described. In a 640x480 frame at the describer's default input
# (448x336) a 100-250 px object spans 5-12 patches; a template upscaled to 448 px would span 32, and DINO
# patch features are not scale-free: a template matches the object best when described at about the size
# the object has in the frame (block-9 features; the sim's 40-60 px AprilTag 0.67-0.69 at 56 px, 0.51-0.52
# at 140-182 px, the sim's cup 0.60 at 42 px and nothing above 0.45 from 84 px on; a 250 px cat 0.60 at
# 140-182 px, nothing at 42-56 px). The object's size in the frame is unknown: the template is described
# at each of these sides and each becomes a query of its own (the paper's rule: a region takes its most
# similar query).
TEMPLATE_SIDES_PX = (42, 56, 84, 112, 140, 182)


def encode_template(
    segmenter: Any, describer: Any, template: Template, sides_px: tuple[int, ...], min_mask_score: float
) -> QueryEncoding:
    """Descriptor of a template picture's dominant object.

    Candidates: a point prompt at the picture's centre and a box prompt over the picture inset by 5 %;
    the one with the best predicted IoU wins among masks with score >= min_mask_score that cover
    2-98 % of the picture. Without such a mask the whole picture is pooled. The picture is described at
    each of the `sides_px` long sides (see TEMPLATE_SIDES_PX): `scales`, one row per side.

    Raises:
        QueryError: the template is not an HxWx3 uint8 image of at least 8x8.
    """
    template.validate()
    img = np.ascontiguousarray(template.image)
    h, w = img.shape[:2]
    emb = segmenter.embed(img)
    inset = Box(0.05 * w, 0.05 * h, 0.95 * w, 0.95 * h)
    best: Mask | None = None
    for cand in (segmenter.point(emb, w / 2.0, h / 2.0), segmenter.box(emb, inset)):
        frac = cand.area / float(h * w)
        if cand.score >= min_mask_score and 0.02 <= frac <= 0.98:
            best = cand if best is None or cand.score > best.score else best
    chosen = best.mask if best is not None else np.ones((h, w), bool)
    descs = []
    for side in sides_px:
        s = side / float(max(h, w))
        feats = describer.features(img, input_hw=(round_to_patch(h * s), round_to_patch(w * s)))
        descs.append(unit(feats.pool(chosen)))
    scales = np.stack(descs).astype(np.float32)
    obj = best.mask if best is not None else None
    return QueryEncoding(unit(scales.mean(axis=0)), None, None, 1.0, scales, obj)
