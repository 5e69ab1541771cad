"""The state TrackSession shares with its fast-path mixins, declared for the type checker.

server.pipeline.session_queries.QueriesMixin and server.pipeline.session_results.ResultsMixin run on
server.pipeline.session.TrackSession's state and call its transitions. SessionState, their base, names that
state (annotations only: nothing is assigned here, TrackSession.__init__ sets every attribute) and, for the
checker alone (under TYPE_CHECKING), the TrackSession methods they call. At run time it is an empty class.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import threading

    import numpy as np

    from server.pipeline.calibration import ScoreModel
    from server.pipeline.geometry import GeometryMatcher
    from server.pipeline.memory import DescriptorMemory
    from server.pipeline.policy import Phase, TrackPolicy
    from server.pipeline.track import BoxTracker
    from server.pipeline.types import Box, Frame, Query, RedetectLevel
    from server.pipeline.worker import FrameBuffer, Worker


class SessionState:
    """TrackSession's attributes that the mixins read or set (their meaning: TrackSession.__init__)."""

    policy: TrackPolicy
    level: RedetectLevel
    catchup_steps: int
    memory: DescriptorMemory
    box_memory: DescriptorMemory
    scores: ScoreModel
    _lock: threading.Lock
    _pending: list[Query] | None
    _pending_at: int | None
    _clear_pending: bool
    _lost_reason: str | None
    _generation: int
    _frames: FrameBuffer
    _phase: Phase
    _tracker: BoxTracker | None
    _tracker_at: int
    _box: Box | None
    _last_good: Box | None
    _acquired_box: Box | None
    _appearance: np.ndarray | None
    _lock_evidence: str
    _seed_similarity: float | None
    _lock_prior: float
    _confidence: float | None
    _fails: int
    _lost_frames: int
    _redetections: int
    _worker_ms: float
    _error: str | None
    _geometry: GeometryMatcher
    _templates: tuple[Any, ...]
    _look: np.ndarray | None
    _worker: Worker

    if TYPE_CHECKING:  # TrackSession's own methods, which the mixins call

        def _transition(self, to: Phase, reason: str, frame: Frame | None = None) -> None: ...
        def _drop_tracker(self) -> None: ...
        def _reset_target(self) -> None: ...
        def _lose(self, reason: str, frame: Frame) -> None: ...
        def _back_to_search(self, reason: str, frame: Frame) -> None: ...
        def _start_tracker(self, frame: Frame, box: Box, tracker: BoxTracker | None = None) -> None: ...
        def _max_area(self, frame: Frame) -> float: ...
        def _new_tracker(self) -> BoxTracker: ...
