"""A running TrackSession's vision settings: applied live, and reported as they are in use.

Every field of `server.settings.VisionSettings` takes effect at once, except `memory_size` (the memories'
capacity), which is refused while the GCS runs: the operator sees what is live in `/api/status`
(track.settings), never a 200 that changed nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from server.pipeline.policy import TrackPolicy
from server.pipeline.track import BoxTracker
from server.pipeline.types import RedetectLevel

if TYPE_CHECKING:
    from server.pipeline.session import TrackSession

DETECTOR_FIELDS = (("proposals", "proposals"), ("threshold", "similarity_threshold"), ("margin", "margin"))
"""(Detector attribute, VisionSettings field) pairs the detector reads on every detection."""


def apply_vision(session: TrackSession, vision: Any) -> None:
    """Apply `vision` to `session` (any thread: each change is one reference assignment).

    The policy, the re-detection level, the tracker kind, size bound and stabilisation (from the next
    tracker start), the check interval and the detector's proposals, threshold and margin change at once.

    Raises:
        ValueError: `memory_size` differs from the running one, or the tracker settings are invalid;
            nothing was changed.
    """
    if vision.memory_size != session.memory.max_size:
        raise ValueError("vision.memory_size cannot change while the GCS runs: restart it to change it")
    policy = TrackPolicy.from_settings(vision)
    BoxTracker(vision.tracker, max_side_px=vision.tracker_max_side_px)  # validates before any change
    session.policy, session.level = policy, RedetectLevel(vision.redetect)
    session.tracker_kind, session.max_side_px = vision.tracker, int(vision.tracker_max_side_px)
    session.stabilise = bool(vision.tracker_stabilise)
    session.memory.tau_frames = session.box_memory.tau_frames = policy.tau_frames
    for attr, field in DETECTOR_FIELDS:
        if hasattr(session.detector, attr):
            setattr(session.detector, attr, getattr(vision, field))


def live_settings(session: TrackSession) -> dict[str, Any]:
    """What `session` runs with now: every TrackPolicy field and the other VisionSettings fields."""
    out: dict[str, Any] = {k: getattr(session.policy, k) for k in session.policy.__dataclass_fields__}
    out |= {"redetect": session.level.value, "tracker": session.tracker_kind,
            "memory_size": session.memory.max_size, "tracker_max_side_px": session.max_side_px,
            "tracker_stabilise": session.stabilise}  # fmt: skip
    for attr, field in DETECTOR_FIELDS:
        if hasattr(session.detector, attr):
            out[field] = getattr(session.detector, attr)
    return out
