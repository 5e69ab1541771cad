"""The tracking session's states, their transitions and every threshold they use, in one place.

A session is always in exactly one `Phase`; `TRANSITIONS` lists where each phase may go, and the session
changes phase only through one `_transition(to, reason)` that checks this table and logs the reason. The
public `TrackStatus` (the API's and the JSON lines' `state`) is a coarser view of the phase (`public()`).

    IDLE ──query──▶ ACQUIRING ──result carried to now──▶ CONFIRMING ──first check passes──▶ TRACKING
      ▲  (box query: the tracker starts at once) ──────▶ CONFIRMING          │  check fails (loss_checks
      │                     │ result stale / wrong lock                      │  in a row, or one hard)
      │                     ▼                                                ▼
      │              ACQUIRE_SEARCH ──found──▶ CONFIRMING                   LOST ──auto──▶ SEARCHING
      │                                                                      ▲               │ found
      └────────── clear (any phase)                      first check fails └── VERIFYING ◀─┘

CONFIRMING: the operator's query is being tracked but no check has compared it with the learnt target
yet (a box query is tracked from the frame it was drawn on while its descriptors are computed); a failed
first check goes back to ACQUIRE_SEARCH (it is still the operator's query). VERIFYING: the same after a
re-detection; a failed first check is a loss (and the region joins the distractor memory).

Scores are calibrated per target (server.pipeline.calibration): a check's or a candidate's similarity is
turned into the probability that the box holds the target, against the target's own passed checks and
negatives from the same frames (the ring of patches around the target, patches away from it, look-alikes
seen so far). The thresholds below are probabilities or geometric ratios, not similarities tuned on a
scenario.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from server.pipeline.calibration import stands_out
from server.pipeline.types import TrackStatus

if TYPE_CHECKING:
    from server.pipeline.calibration import Calibration


class Phase(StrEnum):
    """Where a session is (see the module docstring); appears as `phase` in the JSON lines."""

    IDLE = "idle"
    ACQUIRING = "acquiring"  # waiting for the acquisition of the operator's query
    ACQUIRE_SEARCH = "acquire_search"  # the acquisition's box could not be used: searching fresh frames
    CONFIRMING = "confirming"  # tracking the operator's query, first check pending
    TRACKING = "tracking"  # tracking, verified by a check
    LOST = "lost"
    SEARCHING = "searching"  # auto level: re-detection on fresh frames
    VERIFYING = "verifying"  # tracking a re-detection, first check pending


_ANY = frozenset(Phase)
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.IDLE: frozenset({Phase.ACQUIRING, Phase.CONFIRMING}),
    Phase.ACQUIRING: frozenset({Phase.CONFIRMING, Phase.ACQUIRE_SEARCH, Phase.IDLE}),
    Phase.ACQUIRE_SEARCH: frozenset({Phase.CONFIRMING, Phase.IDLE}),
    Phase.CONFIRMING: frozenset({Phase.TRACKING, Phase.ACQUIRE_SEARCH, Phase.ACQUIRING, Phase.LOST}),
    Phase.TRACKING: frozenset({Phase.LOST, Phase.VERIFYING, Phase.TRACKING}),
    Phase.LOST: frozenset({Phase.SEARCHING, Phase.TRACKING, Phase.LOST}),
    Phase.SEARCHING: frozenset({Phase.VERIFYING, Phase.LOST}),
    Phase.VERIFYING: frozenset({Phase.TRACKING, Phase.LOST, Phase.VERIFYING}),
}
"""Where each phase may go, besides IDLE/ACQUIRING/CONFIRMING (clear or a new query), allowed from any."""
RESTART = frozenset({Phase.IDLE, Phase.ACQUIRING, Phase.CONFIRMING})

_PUBLIC = {
    Phase.IDLE: TrackStatus.IDLE,
    Phase.ACQUIRING: TrackStatus.ACQUIRING,
    Phase.ACQUIRE_SEARCH: TrackStatus.ACQUIRING,
    Phase.CONFIRMING: TrackStatus.TRACKING,
    Phase.TRACKING: TrackStatus.TRACKING,
    Phase.LOST: TrackStatus.LOST,
    Phase.SEARCHING: TrackStatus.REDETECTING,
    Phase.VERIFYING: TrackStatus.TRACKING,
}
TRACKED = frozenset({Phase.CONFIRMING, Phase.TRACKING, Phase.VERIFYING})
"""Phases in which the fast path's tracker gives the box."""
SEARCHES = frozenset({Phase.ACQUIRE_SEARCH, Phase.SEARCHING})
"""Phases in which the slow path searches fresh frames."""


def public(phase: Phase) -> TrackStatus:
    """The API's coarser state for a phase."""
    return _PUBLIC[phase]


def allowed(src: Phase, dst: Phase) -> bool:
    """Whether `src -> dst` is a transition of the table (restarts are allowed from anywhere)."""
    return dst in RESTART or dst in TRANSITIONS.get(src, _ANY)


@dataclass(frozen=True)
class TrackPolicy:
    """Every threshold of the tracking session, each with what it means.

    Probabilities are the calibrated confidence that a box holds the target
    (server.pipeline.calibration.ScoreModel.confidence).
    """

    tau_frames: int = 10
    """Frames between two checks of a tracked box (the paper's tau)."""
    loss_checks: int = 2
    """Failed checks in a row that declare a loss (one first check after an adoption is enough)."""
    loss_confidence: float = 0.5
    """A check fails when the box is less likely the target than the background (probability < 0.5)."""
    hard_loss_confidence: float = 0.02
    """A check this unlikely is a loss at once: the box holds background (the tracker slid off)."""
    accept_confidence: float = 0.9
    """A re-detection (or a template's acquisition) needs this probability of being the target..."""
    beat_negatives: float = 0.0
    """...and its similarity must beat the best negative seen on the recent checks' frames by this much
    (0: strictly above it). The best negative is the nearest look-alike the background offered."""
    floor_similarity: float = 0.3
    """Cosine similarity below which nothing is the target, whatever the calibration says (a sanity bound
    for a target whose negatives all score far lower still)."""
    size_ratio_max: float = 2.5
    """A re-detection's area within this factor (either way) of the last good or the acquired box."""
    max_frame_fraction: float = 0.6
    """A candidate covering more of the frame than this is the background's mask (SAM's whole-image answer),
    never a target found by search, unless the target's own box was that large."""
    full_search_every: int = 6
    """With the target's appearance known, one search pass in this many also runs SAM (the others are
    quickfind: DINO peaks + correlation, about a quarter of the cost)."""
    drift_margin: float = 0.1
    """A check re-centres the tracker on a detection elsewhere only when that scores this much more
    (cosine) than the tracked box, and correlates with the anchor at least this much better."""
    drift_own_ncc: float = 0.45
    """The tracked box correlating under this with the anchor may have drifted off the target..."""
    drift_hit_ncc: float = 0.7
    """...and quickfind must place the anchor elsewhere at least this well to re-centre there."""
    refind_ncc: float = 0.7
    """After a tracker failure, the anchor correlating this well beside the last box restarts it there."""
    reinit_frames: int = 30
    """Tracker level: lost frames before the tracker is re-initialised from its last good box."""
    refit_box: bool = False
    """A check that passes also refits the tracked box to SAM's mask of the object in it (one SAM embedding
    per check): taken when the mask's box overlaps the tracked box by at least half (IoU >= 0.5, the same
    object) and holds the target with accept_confidence, as a re-detection must; the tracker restarts
    there (server.pipeline.check)."""

    def __post_init__(self) -> None:
        for name in ("loss_confidence", "hard_loss_confidence", "accept_confidence"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"{name} must be a probability in (0, 1), got {v}")
        if self.hard_loss_confidence >= self.loss_confidence:
            raise ValueError("hard_loss_confidence must be below loss_confidence")
        if self.tau_frames < 1 or self.loss_checks < 1 or self.full_search_every < 1:
            raise ValueError("tau_frames, loss_checks and full_search_every must be >= 1")

    def accept_similarity(self, cal: Calibration, prior: float = 0.5) -> float:
        """Least similarity of a re-detection under `cal`: where the confidence of a candidate whose prior
        probability is `prior` (calibration.search_prior for a search's) reaches accept_confidence, above
        the best negative of the recent frames (+ beat_negatives), never under floor_similarity."""
        at = cal.similarity_at(self.accept_confidence, prior)
        return max(at, cal.best_negative + self.beat_negatives, self.floor_similarity)

    def unverified_accept(self, cal: Calibration, seed: float | None, prior: float = 0.5) -> float:
        """accept_similarity before any view of the target was verified (no positives yet), when the
        operator's region (or a keypoint placement) gave the lock: `seed` is that region's own similarity
        on its frame. A re-detection must then also resemble that region more than the background: the
        one-positive model (the seed against the negatives, with their own spread) must give it
        accept_confidence at `prior` (standing out of its own frame alone let a patch of ground that merely
        differs from the rest of its frame be adopted while the target was hidden). The seed scores itself
        (its descriptor was made from it), so this asks more than a later view of the target may give:
        a re-detection that falls short waits for the next pass. Without a seed, or with positives, it is
        accept_similarity."""
        base = self.accept_similarity(cal, prior)
        if seed is None or cal.n_pos or not cal.n_neg or seed <= cal.mu_neg:
            return base
        one = replace(cal, mu_pos=seed, n_pos=1)
        return max(base, one.similarity_at(self.accept_confidence, prior))

    def check_confidence(
        self, cal: Calibration, similarity: float, negatives: Any, prior: float = 0.5, look: Any = None
    ) -> float:
        """Probability that a checked box of this `similarity` holds the target, for a box that held it
        with probability `prior` before the check (0.5 for one the tracker carried from the operator's
        region or a verified view; calibration.search_prior for a search's candidate at its first check):
        the calibrated model's once the target has verified views; before any, 0.99 when the box stands
        out of its own frame's `negatives` ((N,) similarities, calibration.stands_out) at loss_confidence,
        with a template's object picture as a second cue when given (`look`: Result.look_scores), else
        0.01."""
        if cal.n_pos:
            return cal.confidence(similarity, prior)
        return 0.99 if stands_out(similarity, negatives, self.loss_confidence, prior, look) else 0.01

    def check_passes(self, confidence: float, similarity: float) -> bool:
        """Whether a check with this confidence (check_confidence) and similarity keeps the target."""
        return confidence >= self.loss_confidence and similarity >= self.floor_similarity

    @classmethod
    def from_settings(cls, vision: Any) -> TrackPolicy:
        """The policy of a `server.settings.VisionSettings` (fields it lacks keep their defaults)."""
        names = set(cls.__dataclass_fields__)
        values = {k: getattr(vision, k) for k in names if hasattr(vision, k)}
        return cls(**values)
