"""Scores calibrated per target, against its own background; negatives; the distractor memory.

A raw similarity means different things on different targets: a textured box on a plain wall scores
0.9 and the wall 0.2, a template of a robot scores its live view 0.7 and grass 0.65. So every similarity
is turned into the probability that a box holds the target, from two samples the session keeps while it
tracks: positives (the target's own scores at passed checks, and at acquisition) and negatives (the same
score of boxes of the target's size on the same frames: a ring around the target and boxes away from it).
The model is linear discriminant analysis of the two samples with a pooled variance: the posterior
p(target | s) = 1 / (1 + exp(-(s - m) (mu_pos - mu_neg) / sigma^2)), m = (mu_pos + mu_neg) / 2, equal
priors. It rises with s and is 0.5 half-way between the two means. Besides it, `best_negative` is the
highest negative of the recent frames: the nearest look-alike the background offered.

Equal priors fit a box the tracker carried from a verified view. A candidate picked by a search is the best
of every place a target-sized box can take in its frame, at most one of which holds the target, so before
its score it is the target with probability `search_prior` (one over that number of places): its posterior
adds the log prior odds, and its similarity must be that much further above the background to reach the
same probability (the winner's curse of a maximum over many places of grass).

The distractor memory (after DaSiamRPN) keeps box descriptors of look-alikes: the hardest negatives and
regions that a re-detection adopted and the next check refused. A candidate that resembles one of them
more than it resembles the target is refused, so the same patch of grass cannot win twice.

Pixels: XYXY, x right, y down. Descriptors: (384,) float32 unit rows (box-pooled DINO).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from server.pipeline.types import Box

SIGMA_FLOOR = 0.03
"""Least spread (cosine) of either sample: a check of the same target on the next frames varies about this
much, so a tighter fit would be false certainty."""
RING_OFFSET = 1.25  # ring negatives: centres 1.25 box sides away, clear of the target's own box
POSITIVES_KEPT = 20
NEGATIVE_FRAMES_KEPT = 8  # the negatives of this many recent frames make `best_negative`
DISTRACTORS_KEPT = 8


@dataclass(frozen=True)
class Calibration:
    """A snapshot of a target's score model, safe to hand to the worker thread.

    Attributes:
        mu_pos, mu_neg: mean similarity of the target and of the negatives (0.0 without that sample).
        sigma: pooled standard deviation (>= SIGMA_FLOOR).
        best_negative: highest negative similarity on the recent frames (-1 without negatives).
        n_pos, n_neg: sample sizes.
        distractors: (D, 384) float32 unit box descriptors of known look-alikes (D may be 0).
    """

    mu_pos: float
    mu_neg: float
    sigma: float
    best_negative: float
    n_pos: int
    n_neg: int
    distractors: np.ndarray

    def confidence(self, similarity: float, prior: float = 0.5) -> float:
        """Probability (0..1) that a box of this similarity holds the target (see the module docstring),
        for a box that held it with probability `prior` before its score (0.5: equal priors).

        Without both samples, or when the target does not score above its negatives (DINO cannot tell it
        from its background), the model knows nothing: 0.5, whatever the prior (a search's pick is then
        taken on other evidence: standing out of its frame, or keypoints; its score says "unknown").
        """
        if not self.separable() or not math.isfinite(similarity):
            return 0.5
        gap = self.mu_pos - self.mu_neg
        z = (similarity - 0.5 * (self.mu_pos + self.mu_neg)) * gap / (self.sigma**2) + logit(prior)
        return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z))))

    def similarity_at(self, confidence: float, prior: float = 0.5) -> float:
        """The similarity at which `confidence(., prior)` equals `confidence` (0..1): +inf when the target
        does not stand out of its negatives, -1 when there are no samples yet."""
        if not self.separable():
            return math.inf if self.n_pos and self.n_neg else -1.0
        mid = 0.5 * (self.mu_pos + self.mu_neg)
        return mid + (logit(confidence) - logit(prior)) * self.sigma**2 / (self.mu_pos - self.mu_neg)

    def separable(self) -> bool:
        """Whether the target scores above its background at all (else only geometry can tell it)."""
        return self.n_pos > 0 and self.n_neg > 0 and self.mu_pos > self.mu_neg

    def resembles_distractor(self, box_descriptor: np.ndarray | None, target_similarity: float) -> bool:
        """True when a candidate's box descriptor is closer to a known look-alike than to the target.

        Args:
            box_descriptor: (384,) unit box-pooled descriptor of the candidate, None: not known.
            target_similarity: the candidate's cosine similarity to the target's box memory.
        """
        if box_descriptor is None or not len(self.distractors):
            return False
        return float(np.max(self.distractors @ box_descriptor)) >= target_similarity


def logit(p: float) -> float:
    """log(p / (1 - p)) of a probability 0 < p < 1: the log odds."""
    return math.log(p / (1.0 - p))


def search_prior(target_area_px: float, frame_area_px: float) -> float:
    """Probability, before its score, that a search's best candidate is the target (module docstring).

    A search ranks every place a box of the target's size can take in the frame, about frame area /
    target area of them (at least 2), and at most one holds the target.

    Args:
        target_area_px: the target's box area, px^2 (its last good or acquired box).
        frame_area_px: the searched frame's area, px^2.

    Returns:
        1 / number of places, in (0, 0.5].
    """
    return 1.0 / max(2.0, frame_area_px / max(1.0, target_area_px))


def stands_out(
    similarity: float,
    negatives: np.ndarray,
    confidence: float,
    prior: float = 0.5,
    look: tuple[float, np.ndarray] | None = None,
) -> bool:
    """Whether a region with no positives to compare with stands out of its own frame's negatives.

    The one-positive case of the model: with mu_pos = similarity, the log likelihood ratio of the target
    against its background is z^2 / 2, z = (similarity - mean(negatives)) / sigma (negative below the
    mean), and the confidence reaches `confidence` when that ratio reaches logit(confidence) -
    logit(prior), i.e. (similarity - mean(negatives)) >= sigma * sqrt(2 (logit(confidence) -
    logit(prior))); the region must also beat every negative. (A template's region, whose object has not
    been seen tracked yet.)

    A second cue of the same boxes (`look`: the correlation of the template picture's object, an evidence
    DINO does not see) adds its ratio: independent cues' log likelihood ratios add (naive Bayes), and the
    region must beat every negative box on the sum.

    Args:
        similarity: the region's similarity (Detector.match_in_box to the query).
        negatives: (N,) similarities of calibration.negative_boxes around it on the same frame.
        confidence: the probability asked for (0..1).
        prior: the region's probability of being the target before its score (search_prior for a region
            picked from a whole frame; 0.5: equal priors).
        look: (the region's, its N negative boxes' (N,)) scores by a second cue (NaN: not scored there).
    """
    if not math.isfinite(similarity):
        return False  # no score is no evidence of the target
    cues = [(similarity, np.asarray(negatives, np.float64).ravel())]
    if look is not None:
        cues.append((look[0], np.asarray(look[1], np.float64).ravel()))
    own, rivals, scored = 0.0, np.zeros(cues[0][1].size), False
    for value, neg in cues:
        if not np.isfinite(value) or neg.size != rivals.size or not np.isfinite(neg).any():
            continue  # a cue without its own background says nothing
        mu, sigma = float(np.nanmean(neg)), max(SIGMA_FLOOR, float(np.nanstd(neg)))
        own += float(_half_square((value - mu) / sigma))
        rivals += np.nan_to_num(_half_square((neg - mu) / sigma))
        scored = True
    if not scored:
        return True
    return bool(own > float(rivals.max()) and own >= logit(confidence) - logit(prior))


def _half_square(z: float | np.ndarray) -> float | np.ndarray:
    """The one-positive log likelihood ratio sign(z) z^2 / 2 of a standardised score z (stands_out)."""
    return np.sign(z) * np.square(z) / 2.0


def empty_calibration() -> Calibration:
    return Calibration(0.0, 0.0, SIGMA_FLOOR, -1.0, 0, 0, np.zeros((0, 384), np.float32))


class ScoreModel:
    """The positives, negatives and distractors of one target (owned by the session's fast path thread)."""

    def __init__(self) -> None:
        self._pos: deque[float] = deque(maxlen=POSITIVES_KEPT)
        self._neg_frames: deque[np.ndarray] = deque(maxlen=NEGATIVE_FRAMES_KEPT)
        self._distractors: deque[tuple[float, np.ndarray]] = deque(maxlen=DISTRACTORS_KEPT)

    def reset(self) -> None:
        """Forget the samples and the look-alikes."""
        self._pos.clear()
        self._neg_frames.clear()
        self._distractors.clear()

    def add_positive(self, similarity: float) -> None:
        if math.isfinite(similarity):
            self._pos.append(float(similarity))

    def add_negatives(self, similarities: np.ndarray) -> None:
        """One frame's negative similarities, (N,) floats."""
        s = np.asarray(similarities, np.float64).ravel()
        s = s[np.isfinite(s)]
        if s.size:
            self._neg_frames.append(s)

    def add_distractor(self, box_descriptor: np.ndarray, similarity: float) -> None:
        """A look-alike's (384,) unit box descriptor and its similarity to the target when it was seen."""
        self._distractors.append((float(similarity), np.asarray(box_descriptor, np.float32).ravel()))

    @property
    def n_positives(self) -> int:
        return len(self._pos)

    def snapshot(self) -> Calibration:
        """The current model as an immutable Calibration."""
        if not self._pos or not self._neg_frames:  # one sample alone: its mean and its own spread
            base = empty_calibration()
            neg = np.concatenate(list(self._neg_frames)) if self._neg_frames else np.zeros(0)
            pos = np.asarray(self._pos, np.float64)
            alone = pos if pos.size else neg
            sigma = max(SIGMA_FLOOR, float(alone.std())) if alone.size > 1 else base.sigma
            return Calibration(float(pos.mean()) if pos.size else base.mu_pos,
                               float(neg.mean()) if neg.size else base.mu_neg, sigma,
                               self._best_negative(), int(pos.size), int(neg.size),
                               self._distractor_rows())  # fmt: skip
        pos = np.asarray(self._pos, np.float64)
        neg = np.concatenate(list(self._neg_frames))
        var = (float(np.sum((pos - pos.mean()) ** 2)) + float(np.sum((neg - neg.mean()) ** 2))) / max(
            1, pos.size + neg.size - 2
        )
        sigma = max(SIGMA_FLOOR, math.sqrt(var))
        return Calibration(float(pos.mean()), float(neg.mean()), sigma, self._best_negative(), int(pos.size),
                           int(neg.size), self._distractor_rows())  # fmt: skip

    def _best_negative(self) -> float:
        return max((float(f.max()) for f in self._neg_frames), default=-1.0)

    def _distractor_rows(self) -> np.ndarray:
        if not self._distractors:
            return np.zeros((0, 384), np.float32)
        return np.stack([d for _, d in self._distractors]).astype(np.float32)


def negative_boxes(box: Box, width: int, height: int, seed: int, away: int = 8) -> list[Box]:
    """Boxes of `box`'s size that do not overlap it: a ring of 8 around it and `away` elsewhere.

    Args:
        box: the target's XYXY box in a width x height frame.
        seed: makes the `away` boxes repeatable (the frame index).
        away: how many boxes at random places clear of the target (box grown by half its size).

    Returns:
        Boxes at least half inside the frame, clipped to it.
    """
    bw, bh = max(box.width, 2.0), max(box.height, 2.0)
    cx, cy = box.center
    centres = [
        (cx + RING_OFFSET * bw * dx, cy + RING_OFFSET * bh * dy)
        for dx in (-1, 0, 1)
        for dy in (-1, 0, 1)
        if dx or dy
    ]
    rng = np.random.default_rng(seed)
    keep_out = box.grown(0.5)
    for _ in range(8 * away):
        if len(centres) >= 8 + away:
            break
        x, y = (
            rng.uniform(bw / 2, max(bw / 2 + 1, width - bw / 2)),
            rng.uniform(bh / 2, max(bh / 2 + 1, height - bh / 2)),
        )
        cand = Box(x - bw / 2, y - bh / 2, x + bw / 2, y + bh / 2)
        if _overlaps(cand, keep_out):
            continue
        centres.append((x, y))
    out = []
    for x, y in centres:
        b = Box(x - bw / 2, y - bh / 2, x + bw / 2, y + bh / 2)
        c = b.clipped(width, height)
        if c.width >= 2 and c.height >= 2 and c.area >= 0.5 * b.area:
            out.append(c)
    return out


def _overlaps(a: Box, b: Box) -> bool:
    return min(a.x1, b.x1) > max(a.x0, b.x0) and min(a.y1, b.y1) > max(a.y0, b.y0)
