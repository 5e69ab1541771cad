"""Long-term tracking metrics from per-frame records (OTB success/precision, VOT-LT, re-detection).

Each sequence is a list of per-frame records: the truth box (None: the target is absent or fully
hidden), the tracker's box (None: it reports nothing) and its confidence that the box is the target
(None with a box: the tracker gives no score; such a box counts at every confidence threshold, as if it
were fully confident). Boxes are XYXY pixels (x1 > x0, y1 > y0).

Definitions (the field's; see the OTB, LaSOT and VOT long-term papers):
- IoU per frame: 0 when either box is missing.
- OTB success curve: for each of `SUCCESS_THRESHOLDS` (21 steps over [0, 1]), the fraction of frames
  with the target visible whose IoU is > the threshold; AUC is the curve's mean. Frames with the target
  absent are not scored here (VOT-LT scores them).
- Precision at 20 px: the fraction of visible frames whose box centre is within 20 px of the truth's
  (a missing box is infinitely far).
- VOT-LT: for a confidence threshold tau, precision Pr(tau) = mean IoU over the frames where a box is
  reported with confidence >= tau (IoU 0 on absent-target frames), recall Re(tau) = sum of those IoUs
  over visible frames / number of visible frames, F = 2 Pr Re / (Pr + Re), maximised over tau (every
  confidence seen). Over several sequences Pr(tau) and Re(tau) are averaged over the sequences first
  (Pr over those with a box at tau), as the VOT toolkit does, then F is maximised.
- Re-detection: after each absence (a run of frames with truth None that follows a visible frame) the
  target reappears on frame r; the delay is the number of frames from r to the first frame f >= r with
  IoU >= 0.5 (0: found on the frame it came back), searched until the next absence or the end; None
  when never found in that window. Seconds = frames / fps.
- False adoption: a frame is false when the tracker reports a box with confidence >= tau* (the
  F-maximising threshold of that sequence, the lowest confidence seen when F is 0 everywhere; a box
  without a confidence always counts) and the target is
  absent or the box's IoU with the truth is < `FALSE_IOU` (the box is on something else). A false
  adoption is a maximal run of consecutive false frames: one confident wrong lock, however long it lasts,
  is one adoption; its frames are counted too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

BoxLike = Sequence[float]
SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)
PRECISION_PX = 20.0  # OTB's centre-error threshold, pixels
REDETECT_IOU = 0.5  # the overlap at which the target counts as found again (the usual success overlap)
FALSE_IOU = 0.1  # below this overlap a box is on something else, not a loose box on the target


@dataclass(frozen=True)
class SequenceRecord:
    """One sequence's per-frame records as arrays.

    Attributes:
        truth: (N, 4) float XYXY pixels, NaN rows where the target is absent.
        boxes: (N, 4) float XYXY pixels, NaN rows where the tracker reports nothing.
        confidence: (N,) float; NaN where no box, +inf where a box came without a confidence.
        fps: frames per second of the source (for re-detection times).
    """

    truth: np.ndarray
    boxes: np.ndarray
    confidence: np.ndarray
    fps: float = 30.0

    @classmethod
    def from_frames(
        cls,
        truth: Sequence[BoxLike | None],
        boxes: Sequence[BoxLike | None],
        confidence: Sequence[float | None],
        fps: float = 30.0,
    ) -> SequenceRecord:
        """Records from per-frame lists of equal length N (boxes XYXY pixels or None)."""
        if not (len(truth) == len(boxes) == len(confidence)):
            n = (len(truth), len(boxes), len(confidence))
            raise ValueError(f"lengths differ: truth {n[0]}, boxes {n[1]}, confidence {n[2]}")
        t = _box_array(truth)
        b = _box_array(boxes)
        c = np.array([np.inf if v is None else float(v) for v in confidence], dtype=float)
        c[np.isnan(b[:, 0])] = np.nan
        return cls(t, b, c, float(fps))

    @property
    def visible(self) -> np.ndarray:
        """(N,) bool: the target is in view."""
        return ~np.isnan(self.truth[:, 0])

    @property
    def reported(self) -> np.ndarray:
        """(N,) bool: the tracker reports a box."""
        return ~np.isnan(self.boxes[:, 0])

    def iou(self) -> np.ndarray:
        """(N,) IoU of the reported box with the truth, 0 where either is missing."""
        return box_iou(self.boxes, self.truth)


def _box_array(boxes: Sequence[BoxLike | None]) -> np.ndarray:
    out = np.full((len(boxes), 4), np.nan)
    for i, b in enumerate(boxes):
        if b is not None:
            out[i] = [float(v) for v in b]
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise IoU of two (N, 4) XYXY arrays, in [0, 1]; 0 where a row of either is NaN or the union is
    empty (the one array IoU of the evaluation: server.evaluation.report uses it too)."""
    ix = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0.0, None)
    iy = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0.0, None)
    inter = ix * iy

    def area(x: np.ndarray) -> np.ndarray:
        return np.clip(x[:, 2] - x[:, 0], 0.0, None) * np.clip(x[:, 3] - x[:, 1], 0.0, None)

    union = area(a) + area(b) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return np.nan_to_num(out, nan=0.0)


def success_curve(rec: SequenceRecord) -> np.ndarray:
    """(21,) fraction of visible frames with IoU > each of SUCCESS_THRESHOLDS (zeros if none visible)."""
    vis = rec.visible
    if not vis.any():
        return np.zeros(len(SUCCESS_THRESHOLDS))
    ious = rec.iou()[vis]
    return (ious[None, :] > SUCCESS_THRESHOLDS[:, None]).mean(axis=1)


def success_auc(rec: SequenceRecord) -> float:
    """OTB success AUC in [0, 1]: the mean of the success curve."""
    return float(success_curve(rec).mean())


def precision_at(rec: SequenceRecord, px: float = PRECISION_PX) -> float:
    """Fraction of visible frames whose centre error is <= px pixels (a missing box never is)."""
    vis = rec.visible
    if not vis.any():
        return 0.0
    ct = (rec.truth[vis, :2] + rec.truth[vis, 2:]) / 2.0
    cb = (rec.boxes[vis, :2] + rec.boxes[vis, 2:]) / 2.0
    err = np.nan_to_num(np.hypot(*(cb - ct).T), nan=np.inf)
    return float((err <= px).mean())


@dataclass(frozen=True)
class LongTermScore:
    """VOT-LT result: the maximum F over confidence thresholds, with its Pr, Re and threshold (None: no
    box was ever reported; +inf: only boxes without a confidence)."""

    f: float
    precision: float
    recall: float
    threshold: float | None


def _pr_re(rec: SequenceRecord, tau: float) -> tuple[float | None, float]:
    """(Pr, Re) of one sequence at threshold tau; Pr None when no box has confidence >= tau."""
    on = rec.reported & (rec.confidence >= tau)
    ious = rec.iou()
    pr = float(ious[on].mean()) if on.any() else None
    n_vis = int(rec.visible.sum())
    re = float(ious[on & rec.visible].sum() / n_vis) if n_vis else 0.0
    return pr, re


def long_term(records: Sequence[SequenceRecord]) -> LongTermScore:
    """VOT-LT F maximised over confidence thresholds, Pr/Re averaged over the sequences at each."""
    confs = [r.confidence[r.reported] for r in records]
    taus = np.unique(np.concatenate(confs)) if confs else np.array([])
    # F 0 at every threshold (every box wrong): the lowest threshold, so that every box counts as claimed
    best = LongTermScore(0.0, 0.0, 0.0, float(taus[0]) if taus.size else None)
    for tau in taus:
        pairs = [_pr_re(r, float(tau)) for r in records]
        prs = [p for p, _ in pairs if p is not None]
        pr = float(np.mean(prs)) if prs else 0.0
        re = float(np.mean([q for _, q in pairs]))
        f = 2 * pr * re / (pr + re) if pr + re > 0 else 0.0
        if f > best.f:
            best = LongTermScore(f, pr, re, float(tau))
    return best


def redetection_frames(rec: SequenceRecord) -> list[int | None]:
    """Frames from each reappearance to the first IoU >= REDETECT_IOU (None: not found before the next
    absence or the end), one entry per absence that follows a visible frame and ends in view."""
    vis, good = rec.visible, rec.iou() >= REDETECT_IOU
    out: list[int | None] = []
    n = len(vis)
    i = 1
    while i < n:
        if vis[i - 1] and not vis[i]:
            r = i
            while r < n and not vis[r]:
                r += 1
            if r == n:
                break
            end = r
            while end < n and vis[end]:
                end += 1
            hits = np.flatnonzero(good[r:end])
            out.append(int(hits[0]) if hits.size else None)
            i = end
        else:
            i += 1
    return out


@dataclass(frozen=True)
class Adoptions:
    """False adoptions of one sequence at a threshold: episodes (maximal runs of false frames) and frames."""

    episodes: int
    frames: int


def false_adoptions(rec: SequenceRecord, tau: float | None) -> Adoptions:
    """Confident boxes (confidence >= tau) on an absent target or with IoU < FALSE_IOU, as episodes.

    Args:
        tau: the confidence threshold (normally the sequence's F-maximising one); None: no box counts.
    """
    if tau is None:
        return Adoptions(0, 0)
    confident = rec.reported & (rec.confidence >= tau)
    false = confident & (~rec.visible | (rec.iou() < FALSE_IOU))
    starts = false & ~np.concatenate([[False], false[:-1]])
    return Adoptions(int(starts.sum()), int(false.sum()))


@dataclass(frozen=True)
class Summary:
    """Every metric of one sequence (or of several: AUC and P@20 averaged over sequences, VOT-LT per
    the VOT toolkit, re-detections and adoptions pooled)."""

    auc: float
    precision_20: float
    lt: LongTermScore
    redetect_frames: list[int | None]
    redetect_s: list[float | None]
    adoptions: Adoptions
    frames: int


def summarise(records: Sequence[SequenceRecord]) -> Summary:
    """All metrics over one or more sequences (each sequence's adoptions at its own F-maximising tau)."""
    if not records:
        raise ValueError("summarise needs at least one sequence")
    frames: list[int | None] = []
    seconds: list[float | None] = []
    episodes = false_frames = 0
    for r in records:
        d = redetection_frames(r)
        frames += d
        seconds += [None if v is None else v / r.fps for v in d]
        a = false_adoptions(r, long_term([r]).threshold)
        episodes, false_frames = episodes + a.episodes, false_frames + a.frames
    return Summary(
        auc=float(np.mean([success_auc(r) for r in records])),
        precision_20=float(np.mean([precision_at(r) for r in records])),
        lt=long_term(records),
        redetect_frames=frames,
        redetect_s=seconds,
        adoptions=Adoptions(episodes, false_frames),
        frames=int(sum(len(r.truth) for r in records)),
    )
