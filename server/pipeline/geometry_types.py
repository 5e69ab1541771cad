"""What the geometric template matcher (server.pipeline.geometry) keeps and returns: keypoint sets, a
template's features, a placement in a frame.

Pixels: x right, y down; homographies map template pixels to frame pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from server.pipeline.types import Box


@dataclass(frozen=True)
class KeySet:
    """Keypoints of one picture by one method.

    Attributes:
        method: "sift" or "orb".
        points_xy: (N, 2) float32 keypoint positions, pixels of the ORIGINAL picture.
        descriptors: (N, 128) float32 (SIFT) or (N, 32) uint8 (ORB); None when N == 0.
    """

    method: str
    points_xy: np.ndarray = field(repr=False)
    descriptors: np.ndarray | None = field(repr=False)

    def __len__(self) -> int:
        return int(self.points_xy.shape[0])


@dataclass(frozen=True)
class TemplateFeatures:
    """The template's expensive part, computed once by `GeometryMatcher.features`.

    Attributes:
        size_wh: (width, height) of the template picture, pixels.
        corners_xy: (4, 2) float32 corners TL, TR, BR, BL, template pixels: the whole picture's, or with an
            object mask its least-area outline rectangle's (server.pipeline.outline).
        sets: method -> KeySet ("sift" and/or "orb").
        ms: time spent extracting, milliseconds.
    """

    size_wh: tuple[int, int]
    corners_xy: np.ndarray = field(repr=False)
    sets: dict[str, KeySet] = field(repr=False)
    ms: float = 0.0

    def keypoints(self, method: str) -> int:
        """How many keypoints the template has for `method` (0 if not extracted)."""
        ks = self.sets.get(method)
        return len(ks) if ks is not None else 0


@dataclass(frozen=True)
class GeoMatch:
    """A geometrically consistent placement of the template in a frame.

    Attributes:
        quad: (4, 2) float32 frame pixels, corners TL, TR, BR, BL projected (see `extent`).
        box: the quad's bounding box clipped to the frame, XYXY pixels.
        homography: (3, 3) float64, template pixels -> frame pixels.
        inliers: matches within `reproj_px` of the homography's prediction.
        tentative: matches that passed the ratio test (one per frame keypoint).
        inlier_ratio: inliers / tentative.
        nfa: number of false alarms (module docstring), >= 0.
        confidence: max(0, 1 - nfa), 0..1.
        method: "sift" or "orb".
        ms: time of this match (frame keypoints + matching + RANSAC), milliseconds.
        part_box: the box of the inliers' frame points (the part of the object seen matching), XYXY px.
        extent: "object": `quad` is the whole template object projected; "matched part": that quad was no
            plausible view (a non-planar object: the homography holds on the matched face only), so `quad`
            is the box of the inliers' template points projected.
    """

    quad: np.ndarray = field(repr=False)
    box: Box
    homography: np.ndarray = field(repr=False)
    inliers: int
    tentative: int
    inlier_ratio: float
    nfa: float
    confidence: float
    method: str
    ms: float
    part_box: Box | None = None
    extent: str = "object"
