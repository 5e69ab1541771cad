"""Typed values that pass between pipeline stages.

Pixels: x right, y down; boxes are XYXY pixels [x0, y0, x1, y1] with x1 > x0, y1 > y0.
Images are HxWx3 uint8 RGB unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from server.pipeline.errors import QueryError


@dataclass(frozen=True)
class Frame:
    """One video frame.

    Attributes:
        image: HxWx3 uint8 RGB.
        index: index of the frame in its source (0-based, counts frames the source decoded).
        t: capture time in seconds on the source's clock (stream PTS or file position).
        received_monotonic: time.monotonic() when the reader got the frame (for staleness checks).
    """

    image: np.ndarray
    index: int
    t: float
    received_monotonic: float = 0.0

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


@dataclass(frozen=True)
class Click:
    """A point on the object, in frame pixels."""

    x: float
    y: float

    def validate(self, width: int, height: int) -> None:
        """Raise QueryError unless the click lies inside a width x height frame."""
        if not (np.isfinite(self.x) and np.isfinite(self.y)):
            raise QueryError(f"click ({self.x}, {self.y}) is not a finite point")
        if not (0 <= self.x < width and 0 <= self.y < height):
            raise QueryError(f"click ({self.x:g}, {self.y:g}) is outside the {width}x{height} frame")


@dataclass(frozen=True)
class Box:
    """An axis-aligned box around the object, XYXY pixels."""

    x0: float
    y0: float
    x1: float
    y1: float

    def validate(self, width: int, height: int) -> None:
        """Raise QueryError unless the box is non-empty and overlaps a width x height frame."""
        vals = (self.x0, self.y0, self.x1, self.y1)
        if not all(np.isfinite(v) for v in vals):
            raise QueryError(f"box {list(vals)} has a non-finite coordinate")
        if self.width < 2 or self.height < 2:
            raise QueryError(f"box {list(vals)} is empty (needs x1 > x0 and y1 > y0, at least 2 px)")
        if self.x1 <= 0 or self.y1 <= 0 or self.x0 >= width or self.y0 >= height:
            raise QueryError(f"box {list(vals)} lies outside the {width}x{height} frame")

    def clipped(self, width: int, height: int) -> Box:
        """The box clipped to a width x height frame."""
        return Box(
            max(0.0, self.x0), max(0.0, self.y0), min(float(width), self.x1), min(float(height), self.y1)
        )

    def as_list(self) -> list[float]:
        return [float(self.x0), float(self.y0), float(self.x1), float(self.y1)]

    def as_tuple(self) -> tuple[float, float, float, float]:
        return float(self.x0), float(self.y0), float(self.x1), float(self.y1)

    def grown(self, frac: float) -> Box:
        """The box grown by `frac` of its width/height on each side (negative: shrunk), same centre."""
        dx, dy = frac * self.width, frac * self.height
        return Box(self.x0 - dx, self.y0 - dy, self.x1 + dx, self.y1 + dy)

    def mask(self, width: int, height: int) -> np.ndarray:
        """(height, width) bool, True on the pixels inside the box (clipped to the frame)."""
        m = np.zeros((height, width), bool)
        x0, y0 = max(0, int(np.floor(self.x0))), max(0, int(np.floor(self.y0)))
        x1, y1 = min(width, int(np.ceil(self.x1))), min(height, int(np.ceil(self.y1)))
        m[y0:y1, x0:x1] = True
        return m

    @property
    def width(self) -> float:
        """x1 - x0, px (negative for an inverted box; `area` counts it as empty)."""
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        """y1 - y0, px."""
        return self.y1 - self.y0

    @property
    def center(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)

    @property
    def area(self) -> float:
        return max(0.0, self.width) * max(0.0, self.height)


@dataclass(frozen=True)
class Template:
    """A picture of the object. image: HxWx3 uint8 RGB (any size >= 8x8)."""

    image: np.ndarray = field(repr=False)

    def validate(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise QueryError("template must be an HxWx3 uint8 RGB image")
        if img.shape[0] < 8 or img.shape[1] < 8:
            raise QueryError(f"template is too small ({img.shape[1]}x{img.shape[0]}; needs >= 8x8)")


TEXT_MAX_CHARS = 200


@dataclass(frozen=True)
class Text:
    """A text query (words naming the object). Needs a CLIP checkpoint (`models.clip_dir`, the torch
    extra; server/pipeline/text_query.py); without one it raises UnsupportedQueryError."""

    text: str

    def words(self) -> str:
        """The text with its white space folded (what CLIP reads)."""
        return " ".join(str(self.text).split())

    def validate(self) -> None:
        words = self.words()
        if not words:
            raise QueryError("a text query needs some words")
        if len(words) > TEXT_MAX_CHARS:
            raise QueryError(f"a text query is at most {TEXT_MAX_CHARS} characters (got {len(words)})")


Query = Click | Box | Template | Text


class TrackStatus(StrEnum):
    """State of a tracking session (the values appear in JSON lines and the API)."""

    IDLE = "idle"
    ACQUIRING = "acquiring"
    TRACKING = "tracking"
    LOST = "lost"
    REDETECTING = "redetecting"


class RedetectLevel(StrEnum):
    """The paper's three re-detection levels, chosen before start."""

    TRACKER = "tracker"
    OPERATOR = "operator"
    AUTO = "auto"


@dataclass(frozen=True)
class Mask:
    """A binary object mask.

    Attributes:
        mask: HxW bool, frame pixels.
        score: the segmenter's predicted IoU (0..1).
    """

    mask: np.ndarray = field(repr=False)
    score: float = 0.0

    @property
    def area(self) -> int:
        return int(np.count_nonzero(self.mask))

    def box(self) -> Box | None:
        """Tight XYXY box around the mask (x1, y1 exclusive), None when empty."""
        ys, xs = np.nonzero(self.mask)
        if xs.size == 0:
            return None
        return Box(float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))


@dataclass(frozen=True)
class TrackState:
    """What the session says about one processed frame.

    Attributes:
        frame: index of the frame in its source.
        t: the frame's time, s.
        state: session state after this frame.
        box: tracked box, XYXY pixels, or None.
        mask: the object's mask when a fresh one was applied on this frame, else None.
        score: calibrated confidence (0..1) that the box holds the target (server.pipeline.calibration),
            None without a box.
        latency_ms: named latencies of this frame (e.g. {"track": 4.1}).
        redetections: how many re-detections the session has made so far.
        error: the session's last worker error (one line), None when its last job succeeded.
        phase: the session's finer state (server.pipeline.policy.Phase value), None when not known.
        phase_s: time since the phase began, s of frame time (e.g. how long it has been acquiring).
    """

    frame: int
    t: float
    state: TrackStatus
    box: Box | None = None
    mask: Mask | None = None
    score: float | None = None
    latency_ms: dict[str, float] = field(default_factory=dict)
    redetections: int = 0
    error: str | None = None
    phase: str | None = None
    phase_s: float | None = None

    def to_json(self) -> dict:
        """JSON-ready dict (the `--jsonl` record)."""
        return {
            "frame": self.frame,
            "t": round(self.t, 4),
            "state": self.state.value,
            "box": [round(v, 1) for v in self.box.as_list()] if self.box else None,
            "score": None if self.score is None else round(float(self.score), 4),
            "latency_ms": {k: round(v, 2) for k, v in self.latency_ms.items()},
            "redetections": self.redetections,
            "error": self.error,
            "phase": self.phase,
            "phase_s": None if self.phase_s is None else round(self.phase_s, 3),
        }
