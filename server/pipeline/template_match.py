"""Template queries with two kinds of evidence: local-feature geometry and DINO appearance, or no box.

A template (a photo of the object) is looked for in a frame two ways:
- geometry (server.pipeline.geometry): keypoints of the template matched to the frame's and a homography
  fitted by RANSAC; its confidence is a lower bound on the probability that the match is not chance
  (an a-contrario model, see that module). It speaks only for rigid, textured objects seen from an angle
  that keeps their local features.
- appearance (server.pipeline.detect.Detector): SAM regions scored by the cosine similarity of their
  pooled DINO descriptor to the template's; it speaks for anything DINO describes, rigid or not, but its
  similarity is not a probability and a region scores best even when the object is absent.

The rule, in order:
1. geometry accepted (confidence >= GeometryMatcher.accept): `score` = the geometric confidence, evidence
   "geometry". The box is the SAM region holding the matched keypoints when the detector proposes one (at
   most `max_area_frac` of the frame), else the projected object (a planar object: also where it is partly
   covered; any size, the homography measures it).
2. else, appearance: the best region whose box (a) covers at most `max_area_frac` of the frame, (b) passes
   the detector's threshold and margin over the runner-up region (settings.vision), and (c) stands out from
   the frame's background: its box-pooled similarity is at least `min_z` standard deviations above that of
   same-size windows elsewhere in the frame (IoU < 0.1 with it; at least MIN_WINDOWS of them, else there is
   no background to tell it from). `score` = its similarity (clipped to 0..1), evidence "appearance".
   Geometry that fails is no evidence against: a soft, turned or untextured object has no consistent
   keypoints; but DINO similarity alone is not (a real box at 0.52, unrelated regions of other photos at
   0.52-0.56), so it must beat the frame's own background.
3. else no box (`box` None, evidence "none"), `score` the best similarity of the regions that could have been
   answers, and `reason` says what each kind of evidence found. Never a region merely because it scores best.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from server.pipeline import proposals as prop
from server.pipeline.geometry import GeoMatch, GeometryMatcher, TemplateFeatures
from server.pipeline.track import iou
from server.pipeline.types import Box

if TYPE_CHECKING:
    from server.pipeline.detect import Detection, Detector, QueryEncoding
    from server.pipeline.types import Frame, Mask, Template

# A template query looks for one object among others: a region over half of the frame is background or
# several objects together (the 78 %-of-the-scene box of issue 11), and a single object that large leaves
# no scene to search. Geometry may still answer a larger object: its homography measures the size.
MAX_AREA_FRAC = 0.5
# A region stands out from its frame when its similarity is a 3-sigma outlier among same-size windows
# elsewhere: were those windows' similarities normal, one would reach it by chance with p ~ 0.001.
MIN_Z = 3.0
# Fewer background windows than this give no usable standard deviation for that test.
MIN_WINDOWS = 8
# Background windows per axis at most (a quarter-size stride, capped: bounds the cost for small regions).
_MAX_STEPS = 16


@dataclass(frozen=True)
class TemplateQuery:
    """A template's expensive part, computed once by `TemplateFinder.encode`.

    Attributes:
        encoding: the Detector's template encoding (DINO descriptors at several scales, object mask).
        features: the template's keypoints (geometry).
    """

    encoding: QueryEncoding = field(repr=False)
    features: TemplateFeatures = field(repr=False)


@dataclass(frozen=True)
class TemplateAnswer:
    """Where a template's object is in a frame, or that it is not there.

    Attributes:
        box: XYXY pixels on the frame, None when the object is not found.
        score: the combined confidence, 0..1 (module docstring: geometric confidence or DINO similarity).
        evidence: "geometry", "appearance" or "none".
        reason: one line saying why (what each kind of evidence found).
        mask: the object's mask on the frame when found (SAM), else None.
        similarity: DINO cosine similarity of the answered region (or of the best refused one), None if no
            region was scored.
        geo: the best geometric placement, accepted or not, None when there was none.
    """

    box: Box | None
    score: float
    evidence: str
    reason: str
    mask: Mask | None = field(default=None, repr=False)
    similarity: float | None = None
    geo: GeoMatch | None = None


class TemplateFinder:
    """Finds a template's object in frames with a Detector (appearance) and a GeometryMatcher.

    Not thread-safe (the Detector and the matcher are not): call it from one worker thread.
    """

    def __init__(
        self,
        detector: Detector,
        geometry: GeometryMatcher | None = None,
        *,
        max_area_frac: float = MAX_AREA_FRAC,
        min_z: float = MIN_Z,
    ) -> None:
        """Args:
        detector: the Detector (real or fake models); its threshold and margin rule appearance answers.
        geometry: the local-feature matcher (default: GeometryMatcher()).
        max_area_frac: appearance answers' boxes cover at most this fraction of the frame (MAX_AREA_FRAC).
        min_z: least lead of an appearance answer over the frame's background, in standard deviations.
        """
        self.detector = detector
        self.geometry = geometry or GeometryMatcher()
        self.max_area_frac = float(max_area_frac)
        self.min_z = float(min_z)

    def reset(self) -> None:
        """Forget the detector's cached frames and the matcher's method choice."""
        self.detector.reset()
        self.geometry.reset()

    def encode(self, template: Template) -> TemplateQuery:
        """DINO encoding and keypoints of a template (the expensive, once-per-query step).

        Raises:
            QueryError: the template is not an HxWx3 uint8 image of at least 8x8.
        """
        enc = self.detector.encode_template(template)
        return TemplateQuery(enc, self.geometry.features(template.image, enc.object_mask))

    def find(self, frame: Frame, query: TemplateQuery) -> TemplateAnswer:
        """The template's object in `frame` by the rule of the module docstring."""
        geo = self.geometry.match(query.features, frame.image)
        if self.geometry.accepted(geo):
            return self._geometric(frame, query, geo)  # type: ignore[arg-type]
        return self._appearance(frame, query, geo)

    def _regions(self, frame: Frame, query: TemplateQuery) -> tuple[list[Detection], list[Detection]]:
        """The detector's scored regions, best first: all of them and those small enough to be answers."""
        cands = self.detector.candidates(frame, query.encoding.queries())
        size = float(frame.width * frame.height)
        return cands, [c for c in cands if c.box.area <= self.max_area_frac * size]

    def _appearance(self, frame: Frame, query: TemplateQuery, geo: GeoMatch | None) -> TemplateAnswer:
        """Rule 2 (or 3): the best region that passes threshold, margin and the background test."""
        geo_note = _geo_note(geo, query.features, self.geometry.current_method)
        cands, small = self._regions(frame, query)
        d, notes = self.detector, []
        for c in small:
            if not prop.accepted(c.score, c.runner_up, d.threshold, d.margin):
                continue
            z = background_z(d, frame, c.box, query.encoding.queries()[c.query_index])
            if z is None or z < self.min_z:
                why = "has no background to compare" if z is None else f"only {z:.1f} sd above the background"
                notes.append(f"region {c.score:.2f} {why}")
                continue
            reason = f"appearance: DINO similarity {c.score:.2f}, {z:.1f} sd above the background; {geo_note}"
            return TemplateAnswer(c.box, _clip01(c.score), "appearance", reason, c.mask, c.score, geo)
        size = float(frame.width * frame.height)
        why = "appearance: " + "; ".join(notes) if notes else _appearance_note(cands, small, size, d)
        best = small[0].score if small else None
        reason = f"not found: {geo_note}; {why}"
        return TemplateAnswer(None, _clip01(best or 0.0), "none", reason, None, best, geo)

    def _geometric(self, frame: Frame, query: TemplateQuery, geo: GeoMatch) -> TemplateAnswer:
        """Rule 1: an accepted geometric match.

        Geometry says the object is there; its extent comes from the best-scoring SAM region (at most
        `max_area_frac` of the frame) that holds the matched part (>= 80 % of the inliers' box inside it),
        the object as the segmenter sees it, which a homography gets wrong for a non-planar object. Without
        such a region the answer is the projected object's box (a planar object: also where it is partly
        covered), or the matched part's when only that is a plausible view.
        """
        n, m = geo.inliers, geo.tentative
        reason = f"geometry: {n} of {m} {geo.method.upper()} matches agree (NFA {geo.nfa:.1e})"
        _, small = self._regions(frame, query)
        part = geo.part_box or geo.box
        holders = [c for c in small if _inside(part, c.box) >= 0.8]
        if holders:
            c = holders[0]
            reason += f"; extent from the SAM region around the matches (similarity {c.score:.2f})"
            return TemplateAnswer(c.box, geo.confidence, "geometry", reason, c.mask, c.score, geo)
        region = self.detector.describe_region(frame, geo.box)
        sim = float(np.max(query.encoding.queries() @ region.descriptor))
        mask = region.mask if region.mask is not None and region.box is not None else None
        if mask is not None and iou(region.box, geo.box) < 0.5:
            mask = None  # SAM segmented something else in the box (a part, a neighbour): no mask
        return TemplateAnswer(
            geo.box, geo.confidence, "geometry", reason + f"; {geo.extent} projected", mask, sim, geo
        )


def _inside(a: Box, b: Box) -> float:
    """The fraction of box a's area inside box b."""
    ix = max(0.0, min(a.x1, b.x1) - max(a.x0, b.x0))
    iy = max(0.0, min(a.y1, b.y1) - max(a.y0, b.y0))
    return ix * iy / a.area if a.area > 0 else 0.0


def _clip01(v: float) -> float:
    return float(min(1.0, max(0.0, v)))


def _geo_note(geo: GeoMatch | None, feats: TemplateFeatures, method: str) -> str:
    """What geometry found when it was not convincing, in a few words."""
    n = feats.keypoints(method)
    if n < 5:
        return f"geometry: the template has {n} keypoints (too plain to match)"
    if geo is None:
        return f"geometry: no consistent placement of the template's {n} keypoints"
    return f"geometry: {geo.inliers} of {geo.tentative} matches agree, not convincing (NFA {geo.nfa:.1e})"


def _appearance_note(cands: list[Detection], small: list[Detection], size: float, d: Detector) -> str:
    """Why no region was an appearance answer."""
    if not cands:
        return "appearance: no region resembles the template"
    if not small:
        frac = cands[0].box.area / size
        return f"appearance: the best region ({cands[0].score:.2f}) covers {frac:.0%} of the frame, too large"
    best = small[0]
    if best.score < d.threshold:
        return f"appearance: best region {best.score:.2f} < threshold {d.threshold:.2f}"
    return f"appearance: best region {best.score:.2f} not {d.margin:.2f} ahead of the runner-up"


def background_z(detector: Detector, frame: Frame, box: Box, query: np.ndarray) -> float | None:
    """How far a box stands out from its frame for `query`: (s - mean) / sd over same-size windows.

    s is the box-pooled DINO similarity of `box` (Detector.describe_box, no inset); the windows tile the
    frame at a quarter of the box's size (at most _MAX_STEPS per axis) and overlap `box` by IoU < 0.1.

    Returns:
        The z-score, or None with fewer than MIN_WINDOWS windows (the box leaves too little frame).
    """
    w, h = box.width, box.height
    xs = _steps(frame.width, w)
    ys = _steps(frame.height, h)
    wins = [Box(x, y, x + w, y + h) for y in ys for x in xs]
    wins = [b for b in wins if iou(b, box) < 0.1]
    if len(wins) < MIN_WINDOWS:
        return None
    neg = np.array([float(detector.describe_box(frame, b, inset=0.0) @ query) for b in wins])
    s = float(detector.describe_box(frame, box, inset=0.0) @ query)
    return (s - float(neg.mean())) / max(float(neg.std()), 1e-6)


def _steps(extent: int, size: float) -> np.ndarray:
    """Window origins along one axis: a quarter-size stride, at most _MAX_STEPS, the last flush."""
    room = max(0.0, extent - size)
    n = min(_MAX_STEPS, int(np.ceil(room / max(size / 4.0, 1.0))) + 1)
    return np.linspace(0.0, room, n)


def confirm(
    matcher: GeometryMatcher, template: TemplateFeatures, image: np.ndarray, box: Box, *, min_iou: float = 0.5
) -> GeoMatch | None:
    """Geometric confirmation of a candidate box (a re-detection) of a textured target.

    Searches the box grown by 25 % on each side; the answer counts only when it is `accepted` and its box
    overlaps `box` by IoU >= `min_iou` (0.5: the VOC rule for "the same object").

    Args:
        matcher: the matcher that made `template`.
        template: the target's features (`matcher.features`).
        image: HxWx3 uint8 RGB frame.
        box: candidate XYXY pixel box on `image`.
        min_iou: least IoU of the geometric box with `box`.

    Returns:
        The geometric match (its `confidence` is the probability-like score) or None when geometry does
        not confirm the box (which, for an untextured target, is no evidence either way).
    """
    found = matcher.match(template, image, roi=box.grown(0.25))
    if not matcher.accepted(found) or iou(found.box, box) < min_iou:  # type: ignore[union-attr]
        return None
    return found


def build_template_finder(detector: Detector) -> TemplateFinder:
    """A TemplateFinder on `detector` with the default GeometryMatcher."""
    return TemplateFinder(detector, GeometryMatcher())
