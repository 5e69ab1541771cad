"""DetectorLike: what the slow path's jobs call on a detector (server.pipeline.detect.Detector provides it).

The jobs (server.pipeline.jobs: acquire and search; server.pipeline.check; their helpers in candidates and
quickfind) take any object with these methods: the real Detector on the models, in the model process or on
the session's worker thread, or a test's fake. A TrackSession takes a DetectorLike or a
server.pipeline.model_process.ModelProcess, which runs the same jobs on a Detector of its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

    from server.pipeline.encodings import Detection, QueryEncoding
    from server.pipeline.types import Box, Frame, Mask, Query


class DetectorLike(Protocol):
    """The detector's methods the jobs use (their meaning: server.pipeline.detect.Detector)."""

    def encode(
        self, frame: Frame, query: Query, *, between: Callable[[], None] | None = None
    ) -> QueryEncoding: ...

    def describe_region(self, frame: Frame, box: Box) -> QueryEncoding: ...

    def segment_box(self, frame: Frame, box: Box) -> Mask | None: ...

    def describe_box(self, frame: Frame, box: Box, inset: float = ...) -> np.ndarray: ...

    def match_in_box(self, frame: Frame, descriptor: np.ndarray, box: Box, inset: float = ...) -> float: ...

    def peaks(self, frame: Frame, descriptor: np.ndarray, k: int) -> list[tuple[float, float, float]]: ...

    def peak_elsewhere(self, frame: Frame, descriptor: np.ndarray, box: Box) -> bool: ...

    def detect(self, frame: Frame, descriptors: np.ndarray) -> list[Detection]: ...
