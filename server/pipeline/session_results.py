"""The half of TrackSession's fast path that applies the worker's results: acquisitions, checks, searches.

A mixin of server.pipeline.session.TrackSession (it uses that class's state and its `_transition`,
`_start_tracker`, `_drop_tracker`, `_lose`, `_back_to_search`, `_reset_target`); split out only to keep each
file readable. Runs on the fast path's thread, like the rest of the session's state changes.
"""

from __future__ import annotations

import logging

import numpy as np

from server.pipeline.calibration import search_prior, stands_out
from server.pipeline.policy import TRACKED, Phase
from server.pipeline.quickfind import refind_near
from server.pipeline.session_state import SessionState
from server.pipeline.types import Box, Frame, Mask, RedetectLevel
from server.pipeline.worker import Result

log = logging.getLogger("server.pipeline.session")


class ResultsMixin(SessionState):
    """Applies finished jobs (see the module docstring)."""

    def _apply_results(self, frame: Frame) -> Mask | None:
        mask = None
        while self._worker.results:
            r = self._worker.results.popleft()
            self._worker_ms = r.worker_ms
            if r.generation != self._generation:
                continue  # computed for a target or a search that no longer exists
            if r.error is not None:
                self._error = r.error
                log.error("tracking worker: %s", r.error)
                if r.kind == "acquire":
                    self._reset_target()
                    self._transition(Phase.IDLE, f"acquisition failed: {r.error}", frame)
                continue
            self._error = None
            if r.kind == "check":
                adopted = self._on_check(r, frame)
            elif r.kind == "acquire":
                adopted = self._on_acquired(r, frame)
            else:  # a search: adopt what it found, else it searches again
                adopted = r.box is not None and r.tracker is not None and self._adopt(r, frame)
            mask = r.mask if adopted and r.mask is not None else mask
        return mask

    def _on_acquired(self, r: Result, frame: Frame) -> bool:
        if r.box is None and r.original is None:
            self._reset_target()
            self._error = r.not_found or "acquisition found no object for the query"
            self._transition(Phase.IDLE, self._error, frame)
            return False
        self._templates, self._look = r.templates, r.look
        self.memory.reset(r.original)
        # A picture's best DINO region (evidence "appearance") is a guess: its descriptor never joins the
        # memory (the picture's own descriptors describe the target; verified views go to box_memory).
        # CLIP's region for words (evidence "text") is learnt from as the operator's: its own descriptor is
        # the only description of the target there is (the memory is made from it): no check could judge it.
        trusted = r.evidence != "appearance"
        for extra in [*r.extras, r.descriptor if trusted else None]:
            if extra is not None:
                self.memory.add(extra)
        if r.box is None:  # a picture whose object is not in view (yet): look for it on the next frames
            self._back_to_search("no region of the frame matches the picture yet", frame)
            return False
        self.box_memory.reset(r.box_descriptor)
        # The operator's region or a keypoint placement is the target: learn from its frame. A picture's
        # best DINO region is a guess: its samples may be of the wrong place and its surround, so nothing
        # is learnt until a check verifies it (a first check with no positives must stand out, _on_check).
        if trusted:
            if r.negatives is not None:
                self.scores.add_negatives(r.negatives)
            self._seed_similarity = r.box_score
            self._learn(r)
            if r.box_score is not None and r.negatives is not None and r.negatives.size:
                log.debug("acquisition of frame %d: own similarity %.2f, negatives %.2f +- %.2f (max %.2f)",
                          r.frame_index, r.box_score, r.negatives.mean(), r.negatives.std(),
                          r.negatives.max())  # fmt: skip
        if self._phase == Phase.CONFIRMING:  # a box query: the fast path already tracks it, from its box
            return False  # (which session_queries made the acquired box)
        negs = r.negatives if r.negatives is not None else np.zeros(0)
        own = r.box_score if r.box_score is not None else -1.0
        prior = self._search_prior(frame, r.box)  # a picture's best region: one of the frame's places
        out = trusted or stands_out(own, negs, self.policy.accept_confidence, prior, r.look_scores)
        if not trusted and r.look_scores is not None:
            _log_look(r, float(stands_out(own, negs, self.policy.accept_confidence, prior)), float(out))
        if not out:
            self._back_to_search(f"the best region ({own:.2f}) does not stand out of its frame", frame)
            return False  # no size reference either: a region refused as the target has no size of it
        self._acquired_box = self._acquired_box or r.box  # a picture's region once it stood out
        if r.tracker is None:  # only its box is stale: keep what it taught (if anything), re-find
            self._last_good = r.box  # the re-find's place and the search's size reference
            self._drop_tracker()
            self._confidence = None
            # A click's object as on its frame is the anchor (the operator's own view of the target, as a
            # box's is); a picture's placement is a detection no check has verified yet: it has none.
            if r.evidence == "operator" and self._appearance is None:
                self._appearance = r.crop
            self._refind_stale(r, frame)
            return False
        return self._adopt(r, frame)

    def _refind_stale(self, r: Result, frame: Frame) -> None:
        """An acquisition that could not be carried to now (its frame left the buffer, or a break): the
        target is looked for where it was, first, by its anchor beside the acquired box on this frame
        (quickfind.refind_near, no models); the tracker started there is the operator's target only once
        the first check finds it standing out (CONFIRMING). Elsewhere, the fresh frames are searched
        (quick passes with the anchor, SAM one pass in `full_search_every`)."""
        assert r.box is not None
        stale = f"acquisition result of frame {r.frame_index} is stale at frame {frame.index}"
        hit = None
        if self._appearance is not None:
            hit = refind_near(frame.image, r.box, self._appearance, min_ncc=self.policy.refind_ncc)
        if hit is None:
            self._transition(Phase.ACQUIRE_SEARCH, f"{stale}: not beside its box, searching", frame)
            return
        self._start_tracker(frame, hit[1])
        self._lock_evidence, self._lock_prior = r.evidence, 0.5
        self.memory.mark(frame.index)
        self._transition(Phase.CONFIRMING, f"{stale}: re-found beside its box (ncc {hit[0]:.2f})", frame)

    def _search_prior(self, frame: Frame, box: Box | None = None) -> float:
        """calibration.search_prior of a candidate the size of `box` (else the target's last good or
        acquired box; 0.5 when no size is known) on `frame`."""
        ref = box or self._last_good or self._acquired_box
        return search_prior(ref.area, frame.width * frame.height) if ref is not None else 0.5

    def _learn(self, r: Result) -> None:
        """The hardest negatives of the acquisition's frame as look-alikes. Its own box is no positive: the
        memory was made from it, so it scores itself near 1 (0.99 live), far above any later view."""
        for sim, desc in r.hard:
            self.scores.add_distractor(desc, sim)

    def _adopt(self, r: Result, frame: Frame) -> bool:
        """Take over a caught-up tracker (acquisition, search, check correction); never one across a gap."""
        assert r.tracker is not None
        new, ok, box = r.tracker, True, r.tracker.box
        if r.tracked_to < frame.index:
            _, gap = self._frames.since(r.tracked_to)
            ok, box = (False, None) if gap else new.update(frame.image)
        if not ok or box is None:
            if self._phase == Phase.ACQUIRING:
                self._transition(Phase.ACQUIRE_SEARCH, "acquisition could not be carried to now", frame)
            return False  # stale or lost during catch-up: search the fresh frames
        log.info("%s result of frame %d (tracked to %d) adopted at frame %d: box %s, similarity %.2f",
                 r.kind, r.frame_index, r.tracked_to, frame.index, [round(v) for v in box.as_list()],
                 r.score or 0.0)  # fmt: skip
        self._drop_tracker()  # results of the job that found it are done
        self._start_tracker(frame, box, new)
        if r.kind != "check":  # a check's re-centring keeps the lock's evidence
            self._lock_evidence = r.evidence
            # a DINO region picked from the whole frame is one of many places; keypoints are their own test
            self._lock_prior = self._search_prior(frame, box) if r.evidence == "appearance" else 0.5
        self._tracker_at = frame.index
        if r.kind == "check":
            what = "refitted the box to its object's mask" if r.refit else "re-centred the tracker"
            self._transition(self._phase, f"check {what}", frame)
        elif r.kind == "acquire" or self._phase == Phase.ACQUIRE_SEARCH:
            self._transition(Phase.CONFIRMING, f"{r.kind} result carried to now", frame)
        else:
            self._redetections += 1
            self._transition(Phase.VERIFYING, f"re-detected (similarity {r.score or 0.0:.2f})", frame)
        cal = self.scores.snapshot()
        self._confidence = cal.confidence(r.score, self._lock_prior) if r.score is not None else None
        self.memory.mark(frame.index)
        return True

    def _on_check(self, r: Result, frame: Frame) -> bool:
        """Apply a check. Returns True when it re-centred the tracker on a detection."""
        if self._phase not in TRACKED or r.descriptor is None or r.score is None:
            return False
        if r.tracker is not None and self._adopt(r, frame) and not r.refit:
            return True  # moved off a failing box: judged by the next check (a refit is judged now)
        if r.box_score is not None:  # a move not adopted (or whose catch-up failed: no tracker): judge the
            r.score = r.box_score  # box the tracker is on, not the detection elsewhere
        cal = self.scores.snapshot()
        negs = r.negatives if r.negatives is not None else np.zeros(0)
        # a first check judges the lock at its prior: a search's winner must prove itself on a fresh frame
        prior = self._lock_prior if self._phase != Phase.TRACKING else 0.5
        conf = self.policy.check_confidence(cal, r.score, negs, prior, r.look_scores)  # none yet: stand out
        if not cal.n_pos and r.look_scores is not None:  # what the template's look added (for the log)
            _log_look(r, self.policy.check_confidence(cal, r.score, negs, prior), conf)
        self.scores.add_negatives(negs)
        log.debug("check of frame %d: similarity %.3f, confidence %.2f (target %.2f, negatives %.2f +- %.2f)",
                  r.frame_index, r.score, conf, cal.mu_pos, cal.mu_neg, cal.sigma)  # fmt: skip
        if self.policy.check_passes(conf, r.score):
            self._pass_check(r, conf, frame)
            return False
        self._confidence = conf
        self._fails += 1
        if self.level == RedetectLevel.TRACKER:
            return False
        why = f"check failed {self._fails} time(s) (similarity {r.score:.2f}, confidence {conf:.2f})"
        if self._phase == Phase.CONFIRMING:
            if self._lock_evidence == "appearance":  # a DINO guess, refused: its box is no size reference
                self._last_good = self._acquired_box = None  # (a turtle's keypoints were refused for 50 s)
            self._back_to_search(f"first {why}", frame)
            # What the lock held is a known look-alike only when the operator or keypoints placed it (the
            # tracker then drifted onto it). A picture's DINO region that fails its first check may be the
            # target itself, off-centre in its box (a ring negative then holds the rest of it): remembered,
            # every later search would refuse the target.
            if self._lock_evidence != "appearance":
                self.scores.add_distractor(r.descriptor, r.score)
        elif self._phase == Phase.VERIFYING:
            self.scores.add_distractor(r.descriptor, r.score)  # a false adoption: never this one again
            self._lose(f"re-detection refused: {why}", frame)
        elif self._fails >= self.policy.loss_checks or conf < self.policy.hard_loss_confidence:
            self._lose(why, frame)
        return False

    def _pass_check(self, r: Result, conf: float, frame: Frame) -> None:
        assert r.descriptor is not None
        assert r.score is not None
        self._fails, self._confidence = 0, conf
        if self._appearance is None:  # the anchor: the target as first verified after the query
            self._appearance = r.crop
        self.box_memory.add(r.descriptor)
        self.scores.add_positive(r.score)
        for sim, desc in r.hard:  # negatives within two spreads of the target (Job.hard_above)
            self.scores.add_distractor(desc, sim)
        if self._phase != Phase.TRACKING:
            self._transition(Phase.TRACKING, f"check passed (confidence {conf:.2f})", frame)


def _log_look(r: Result, alone: float, joint: float) -> None:
    """DEBUG: a template look's scores on a result's frame and the verdict with and without them."""
    assert r.look_scores is not None
    own, negs = r.look_scores
    seen = negs[np.isfinite(negs)]
    mean, best = (float(seen.mean()), float(seen.max())) if seen.size else (float("nan"), float("nan"))
    log.debug("%s of frame %d: template look %.2f (negatives %.2f, best %.2f): %.2f with it, %.2f by DINO "
              "alone", r.kind, r.frame_index, own, mean, best, joint, alone)  # fmt: skip
