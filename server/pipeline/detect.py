"""The detector (the paper's Detection section): queries -> descriptors, frames -> scored object regions.

A query (click, box, template) becomes a mask-pooled DINO descriptor. Detection proposes object regions
(SAM masks), pools each region's DINO features and compares it by cosine similarity with the query
descriptors; each region takes its most similar query; a region is kept if its similarity reaches the
threshold and beats the runner-up region by the margin.

Two proposal modes:
- "everything": the FAn baseline, a whole-frame grid of SAM point prompts + NMS, every mask pooled.
- "guided" (default): peaks of the DINO similarity map to the queries -> a few SAM prompts (the peak as a
  point plus the box of the similarity blob around it). When no patch of the frame reaches `peak_floor`,
  guided detection returns [] without running SAM at all.
"""

from __future__ import annotations

import time
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from server.pipeline import proposals as prop
from server.pipeline.click import click_mask
from server.pipeline.describe import patch_span, unit
from server.pipeline.encodings import Detection, QueryEncoding
from server.pipeline.errors import QueryError, UnsupportedQueryError
from server.pipeline.template_encode import TEMPLATE_SIDES_PX, encode_template
from server.pipeline.text_query import TEXT_UNSUPPORTED
from server.pipeline.types import Box, Click, Frame, Mask, Query, Template, Text

if TYPE_CHECKING:
    from collections.abc import Callable

    from server.pipeline.model_settings import ModelSettings

PROPOSAL_MODES = ("guided", "everything")
DESCRIPTOR_DIM = 384
# describe_box trims this fraction of a tracked box from each side: the tracker's box hugs the object
# loosely, and the trimmed core holds mostly the object's patches.
BOX_INSET = 0.15


@dataclass
class _FrameCache:
    embedding: Any = None
    features: Any = None


class Detector:
    """Encodes queries and detects them in frames, with real (or fake) Segmenter and Describer.

    Not thread-safe: call it from one worker thread. Per-frame SAM embeddings and DINO feature maps are
    cached (the last `cache_frames` frames, keyed by frame.index plus a pixel fingerprint), so encode,
    describe_region and detect on the same frame pay the encoders once.
    """

    def __init__(
        self,
        segmenter: Any,
        describer: Any,
        *,
        proposals: str = "guided",
        threshold: float = 0.5,
        margin: float = 0.02,
        max_prompts: int = 8,
        peak_floor: float = 0.45,
        min_mask_score: float = 0.5,
        dedupe_iou: float = 0.7,
        same_object: float = 0.5,
        cache_frames: int = 2,
        template_sides_px: tuple[int, ...] = TEMPLATE_SIDES_PX,
        blob_rel: float = 0.7,
        texter: Any = None,
    ) -> None:
        """Args:
        segmenter: a Segmenter (embed, predict, point, box, everything).
        describer: a Describer (features -> FeatureMap with pool, similarity).
        proposals: "guided" or "everything".
        threshold: least cosine similarity of a detection.
        margin: least lead of a detection's similarity over its runner-up.
        max_prompts: guided mode: at most this many SAM prompts per frame.
        peak_floor: guided mode: similarity-map peaks below this are not prompted. Peaks run about as high
            as the pooled score of the region under them, so this sits below the threshold (measured: a
            clicked cat's peak 0.97 with its region 0.99; with the cat hidden the highest patch was 0.38).
        min_mask_score: SAM masks with a lower predicted IoU are not proposals.
        dedupe_iou: proposals overlapping a better one by more IoU are dropped.
        same_object: containment (intersection / smaller area) above which two regions count as one object.
        cache_frames: how many frames' encoder outputs to keep.
        template_sides_px: long sides (px) at which templates are described (descriptors averaged).
        blob_rel: guided mode: the similarity blob around a peak (its box is the prompt) spans the cells
            >= blob_rel * peak.
        texter: CLIP for text queries (torch_backend.text.TextMatcher); None refuses them.
        """
        if proposals not in PROPOSAL_MODES:
            raise ValueError(f"proposals must be one of {PROPOSAL_MODES}, got {proposals!r}")
        self.segmenter = segmenter
        self.describer = describer
        self.proposals = proposals
        self.threshold = float(threshold)
        self.margin = float(margin)
        self.max_prompts = int(max_prompts)
        self.peak_floor = float(peak_floor)
        self.min_mask_score = float(min_mask_score)
        self.dedupe_iou = float(dedupe_iou)
        self.same_object = float(same_object)
        self.cache_frames = max(1, int(cache_frames))
        self.template_sides_px = tuple(int(v) for v in template_sides_px) or TEMPLATE_SIDES_PX
        self.blob_rel = float(blob_rel)
        self.texter = texter
        self._cache: OrderedDict[tuple, _FrameCache] = OrderedDict()
        self.last_timings_ms: dict[str, float] = {}

    def reset(self) -> None:
        """Forget cached frames and timings."""
        self._cache.clear()
        self.last_timings_ms = {}

    def encode(
        self, frame: Frame, query: Query, *, between: Callable[[], None] | None = None
    ) -> QueryEncoding:
        """Turn an operator query into a descriptor.

        Click/Box -> SAM prompt on `frame` -> mask -> pooled descriptor. Template -> descriptor of the
        picture's dominant object (`frame` unused). Text -> SAM's whole-frame regions, CLIP, the answer's
        mask pooled by DINO (text_query), with `between` (a job's checkpoint) before CLIP and before DINO.

        Raises:
            QueryError: the click/box lies outside the frame, the box is empty, the template is malformed,
                a click hits no object, or no region is the text's object (text_query.TextNotFoundError).
            UnsupportedQueryError: a Text query without a CLIP checkpoint.
        """
        if isinstance(query, Text):
            if self.texter is None:
                raise UnsupportedQueryError(TEXT_UNSUPPORTED)
            from server.pipeline.text_query import encode_text

            regions = self._everything(frame)
            return encode_text(frame, query, regions, self.texter, self._pool_on(frame), between=between)
        if isinstance(query, Template):
            return self.encode_template(query)
        if isinstance(query, Click):
            return self._encode_click(frame, query)
        if isinstance(query, Box):
            return self.describe_region(frame, query)
        raise QueryError(f"unknown query kind {type(query).__name__}")

    def _encode_click(self, frame: Frame, click: Click) -> QueryEncoding:
        """A click's object: SAM's mask under the point (server.pipeline.click.click_mask) pooled."""
        click.validate(frame.width, frame.height)
        mask = click_mask(
            self.segmenter, self._embedding(frame), float(click.x), float(click.y), frame.width, frame.height
        )
        box = mask.box()
        if box is None:
            raise QueryError(f"no object found at click ({click.x:g}, {click.y:g})")
        return QueryEncoding(self._features(frame).pool(mask.mask), mask, box, float(mask.score))

    def describe_region(self, frame: Frame, box: Box) -> QueryEncoding:
        """SAM box prompt -> mask (kept within the box grown by 10 %) -> pooled descriptor.

        When SAM finds nothing in the box, the box itself stands in for the mask (score 0.0).

        Raises:
            QueryError: the box is empty or outside the frame.
        """
        box.validate(frame.width, frame.height)
        box = box.clipped(frame.width, frame.height)
        mask = self.segmenter.box(self._embedding(frame), box)
        m = mask.mask & box.grown(0.1).mask(frame.width, frame.height)
        score = float(mask.score)
        if not m.any():
            m, score = box.mask(frame.width, frame.height), 0.0
        region = Mask(m, score)
        return QueryEncoding(self._features(frame).pool(m), region, region.box(), score)

    def segment_box(self, frame: Frame, box: Box) -> Mask | None:
        """SAM's mask (HxW bool, score = its predicted IoU) of the object in an XYXY pixel box on `frame`
        (the frame's embedding is cached); None without a segmenter or for a box off the frame."""
        if self.segmenter is None:
            return None
        clipped = box.clipped(frame.width, frame.height)
        if clipped.width < 1 or clipped.height < 1:
            return None
        return self.segmenter.box(self._embedding(frame), clipped)

    def describe_box(self, frame: Frame, box: Box, inset: float = BOX_INSET) -> np.ndarray:
        """DINO-only descriptor of a box (no SAM): the patches inside the box shrunk by `inset` pooled.

        The cheap verification descriptor: one DINO pass per frame (cached), no segmentation. Compare it
        only with other box-pooled descriptors (it carries some background that a mask-pooled one lacks).

        Args:
            frame: the frame.
            box: XYXY pixel box on `frame`.
            inset: fraction of the box's width and height trimmed from each side (0 <= inset < 0.5).

        Returns:
            (384,) float32 unit descriptor.

        Raises:
            QueryError: the box is empty or outside the frame.
        """
        box.validate(frame.width, frame.height)
        box = box.clipped(frame.width, frame.height).grown(-min(max(inset, 0.0), 0.45))
        return unit(self._features(frame).pool_box(box))

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box, inset: float = BOX_INSET) -> float:
        """How well the box holds the object of a mask-pooled `descriptor`, DINO only (no SAM).

        The patches inside the box (shrunk by `inset`) are pooled with weights max(0, similarity to
        `descriptor`), so the object's patches dominate the background's, and the pool is compared with
        `descriptor`: comparable with detection scores (about 0.9+ on the object, low on other things).

        Returns:
            Cosine similarity in [-1, 1].
        """
        box.validate(frame.width, frame.height)
        b = box.clipped(frame.width, frame.height).grown(-min(max(inset, 0.0), 0.45))
        feats = self._features(frame)
        d = unit(descriptor)
        y0, y1, x0, x1 = patch_span(b, feats.patches.shape[:2], (frame.width, frame.height))
        patches = feats.patches[y0:y1, x0:x1].reshape(-1, feats.patches.shape[2])
        w = np.clip(patches @ d, 0.0, None)
        if float(w.sum()) <= 0.0:
            return float(np.max(patches @ d))
        return float(unit((w[:, None] * patches).sum(axis=0)) @ d)

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list[tuple[float, float, float]]:
        """The k strongest peaks >= peak_floor of the DINO similarity map to `descriptor` (no SAM).

        Returns:
            [(x, y, similarity)], pixels of the peak cells' centres, strongest first.
        """
        sim = self._features(frame).similarity(descriptor)
        found = prop.find_peaks(sim, k, self.peak_floor)
        xy = prop.grid_to_pixels(found, sim.shape, (frame.width, frame.height))
        return [(float(x), float(y), p.value) for (x, y), p in zip(xy, found, strict=True)]

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool:
        """Whether the DINO similarity map to `descriptor` peaks away from `box` (cached features only).

        True when the best patch outside the box grown by 25 % reaches `peak_floor` and beats the best
        patch inside it: only then can a detection find the object elsewhere, so a drift check runs SAM.
        """
        feats = self._features(frame)
        sim = feats.similarity(descriptor)
        y0, y1, x0, x1 = patch_span(box.grown(0.25), sim.shape, (frame.width, frame.height))
        inside = sim[y0:y1, x0:x1]
        outside = sim.copy()
        outside[y0:y1, x0:x1] = -np.inf
        best_out = float(outside.max())
        best_in = float(inside.max()) if inside.size else -1.0
        return best_out >= self.peak_floor and best_out > best_in

    def encode_template(self, template: Template) -> QueryEncoding:
        """Descriptor of a template picture's dominant object, at each of `template_sides_px`
        (server.pipeline.template_encode.encode_template). Raises QueryError for a malformed picture."""
        return encode_template(
            self.segmenter, self.describer, template, self.template_sides_px, self.min_mask_score
        )

    # ---- detection ----------------------------------------------------------------------------------

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list[Detection]:
        """Find the queries' objects in a frame.

        Args:
            frame: the frame.
            descriptors: (Q, 384) or (384,) query descriptors (normalised here again).

        Returns:
            Regions with score >= threshold and score - runner_up >= margin, best first, none of them the
            same object as a better one. [] when nothing qualifies.
        """
        out: list[Detection] = []
        for d in self.candidates(frame, descriptors):
            if not prop.accepted(d.score, d.runner_up, self.threshold, self.margin):
                continue
            if all(prop.containment(d.mask.mask, k.mask.mask) <= self.same_object for k in out):
                out.append(d)
        return out

    def candidates(self, frame: Frame, descriptors: np.ndarray) -> list[Detection]:
        """Every proposed region, scored and assigned, best first, before threshold and margin.

        Raises:
            ValueError: descriptors of the wrong shape or not finite.
        """
        queries = prop.unit_rows(descriptors)
        self.last_timings_ms = {}
        t0 = time.perf_counter()
        masks = self._guided(frame, queries) if self.proposals == "guided" else self._everything(frame)
        t1 = time.perf_counter()
        self.last_timings_ms["proposals"] = (t1 - t0) * 1e3
        masks = [m for m in masks if m.score >= self.min_mask_score and m.area > 0]
        if not masks:
            return []
        iou, cont = prop.overlap_matrices([m.mask for m in masks])
        keep = prop.dedupe(np.array([m.score for m in masks]), iou, self.dedupe_iou)
        masks = [masks[i] for i in keep]
        cont = cont[np.ix_(keep, keep)]
        feats = self._features(frame)
        descs = np.stack([unit(feats.pool(m.mask)) for m in masks])
        scored = prop.assign(descs, queries, cont > self.same_object)
        self.last_timings_ms["score"] = (time.perf_counter() - t1) * 1e3
        return [  # every mask kept has area > 0 (above): its box() is never None
            Detection(cast(Box, masks[s.region].box()), masks[s.region], s.score, s.query, s.runner_up)
            for s in scored
        ]

    def _guided(self, frame: Frame, queries: np.ndarray) -> list[Mask]:
        """Masks from SAM prompts at the strongest peaks of the similarity map to any query.

        Each prompt is the peak as a foreground point plus the box of the similarity blob around it (cells
        >= blob_rel * peak): a lone point often gets a part (a face) whose few pooled patches score high
        against anything, while the blob's box makes SAM return the whole object, as grid prompts do.
        """
        feats = self._features(frame)
        sim = np.max(np.stack([feats.similarity(q) for q in queries]), axis=0)
        peaks = prop.find_peaks(sim, self.max_prompts, self.peak_floor)
        self.last_timings_ms["peaks"] = float(len(peaks))
        if not peaks:
            return []
        xy = prop.grid_to_pixels(peaks, sim.shape, (frame.width, frame.height))
        emb = self._embedding(frame)
        masks: list[Mask] = []
        for peak, (x, y) in zip(peaks, xy, strict=True):
            xi, yi = min(int(x), frame.width - 1), min(int(y), frame.height - 1)
            # A peak inside an object already segmented would only segment it again.
            if any(m.mask[yi, xi] for m in masks):
                continue
            box = Box(*prop.blob_box(sim, peak, self.blob_rel, (frame.width, frame.height)))
            point = np.array([[x, y]], np.float32)
            masks.append(self.segmenter.predict(emb, point, np.array([1]), box=box))
        self.last_timings_ms["prompts"] = float(len(masks))
        return masks

    def _everything(self, frame: Frame) -> list[Mask]:
        """The FAn baseline: whole-frame grid prompts + NMS (the segmenter's everything())."""
        masks = list(self.segmenter.everything(self._embedding(frame)))
        self.last_timings_ms["prompts"] = float(len(masks))
        return masks

    # ---- per-frame cache ----------------------------------------------------------------------------

    def _entry(self, frame: Frame) -> _FrameCache:
        img = frame.image
        # frame.index alone can repeat across sources; a strided pixel checksum tells frames apart cheaply.
        key = (frame.index, img.shape, zlib.crc32(np.ascontiguousarray(img[::16, ::16]).tobytes()))
        entry = self._cache.get(key)
        if entry is None:
            entry = self._cache[key] = _FrameCache()
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return entry

    def _embedding(self, frame: Frame) -> Any:
        entry = self._entry(frame)
        if entry.embedding is None:
            t0 = time.perf_counter()
            entry.embedding = self.segmenter.embed(frame.image)
            self.last_timings_ms["embed"] = (time.perf_counter() - t0) * 1e3
        return entry.embedding

    def _pool_on(self, frame: Frame) -> Callable[[np.ndarray], np.ndarray]:  # DINO's pass when first used
        return lambda mask: self._features(frame).pool(mask)

    def _features(self, frame: Frame) -> Any:
        entry = self._entry(frame)
        if entry.features is None:
            t0 = time.perf_counter()
            entry.features = self.describer.features(frame.image)
            self.last_timings_ms["features"] = (time.perf_counter() - t0) * 1e3
        return entry.features


def load_detector(models: ModelSettings, *, proposals: str, threshold: float, margin: float) -> Detector:
    """A Detector on the real models that `models` names, with the vision settings' detection parameters
    (server.factory.build_detector passes them from the app's settings).

    Raises:
        ModelError: a model file is missing or corrupt (the message names the fixing command).
    """
    from server.pipeline.models import load_describer, load_segmenter
    from server.pipeline.torch_backend.load import text_matcher  # None without models.clip_dir

    return Detector(
        load_segmenter(models),
        load_describer(models),
        proposals=proposals,
        threshold=threshold,
        margin=margin,
        texter=text_matcher(models),
    )
