"""Pure helpers of the detector: similarity-map peaks, mask overlaps, query assignment, acceptance.

Nothing here runs a model. Masks are HxW bool in frame pixels; descriptors are unit-norm float32 rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Peak:
    """A local maximum of a patch-grid similarity map.

    Attributes:
        row, col: patch-grid cell (0-based).
        value: cosine similarity at that cell.
    """

    row: int
    col: int
    value: float


def find_peaks(sim: np.ndarray, k: int, floor: float, radius: int = 1) -> list[Peak]:
    """Top-k local maxima of a similarity map, strongest first.

    Args:
        sim: (h, w) float similarity map on the patch grid.
        k: at most this many peaks.
        floor: peaks below this value are dropped.
        radius: a peak is the maximum of its (2*radius+1)^2 neighbourhood; peaks closer than this are merged.

    Returns:
        Up to k peaks, by decreasing value. Plateaus yield one peak each.
    """
    if sim.ndim != 2 or sim.size == 0 or k <= 0:
        return []
    s = np.nan_to_num(sim.astype(np.float32), nan=-np.inf)
    size = 2 * radius + 1
    dilated = cv2.dilate(s, np.ones((size, size), np.uint8))
    rows, cols = np.nonzero((s >= dilated) & (s >= floor))
    order = np.argsort(-s[rows, cols], kind="stable")
    peaks: list[Peak] = []
    for i in order:
        r, c = int(rows[i]), int(cols[i])
        # Plateau cells all equal their dilation; keep the first one of each neighbourhood.
        if any(abs(p.row - r) <= radius and abs(p.col - c) <= radius for p in peaks):
            continue
        peaks.append(Peak(r, c, float(s[r, c])))
        if len(peaks) == k:
            break
    return peaks


def grid_to_pixels(peaks: list[Peak], grid_hw: tuple[int, int], image_wh: tuple[int, int]) -> np.ndarray:
    """Centres of patch-grid cells in image pixels.

    Args:
        peaks: cells on an (h, w) grid that covers the whole image.
        grid_hw: (h, w) of the grid.
        image_wh: (width, height) of the image, px.

    Returns:
        (N, 2) float32 xy pixels (x right, y down).
    """
    h, w = grid_hw
    width, height = image_wh
    xy = [((p.col + 0.5) * width / w, (p.row + 0.5) * height / h) for p in peaks]
    return np.asarray(xy, np.float32).reshape(-1, 2)


def blob_box(sim: np.ndarray, peak: Peak, rel: float, image_wh: tuple[int, int]) -> tuple[float, ...]:
    """Extent of the similarity blob around a peak: the cells >= rel * peak.value connected to the peak.

    Args:
        sim: (h, w) similarity map on a patch grid covering the whole image.
        peak: a cell of `sim`.
        rel: fraction of the peak's value that bounds the blob (0..1).
        image_wh: (width, height) of the image, px.

    Returns:
        (x0, y0, x1, y1) image pixels of the blob's cells.
    """
    h, w = sim.shape
    blob = (sim >= rel * peak.value).astype(np.uint8)
    blob[peak.row, peak.col] = 1
    _, labels = cv2.connectedComponents(blob, connectivity=4)
    ys, xs = np.nonzero(labels == labels[peak.row, peak.col])
    sx, sy = image_wh[0] / w, image_wh[1] / h
    return float(xs.min() * sx), float(ys.min() * sy), float((xs.max() + 1) * sx), float((ys.max() + 1) * sy)


def overlap_matrices(masks: list[np.ndarray], step: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise IoU and containment of masks, on a subsampled pixel grid (cheap for tens of masks).

    Args:
        masks: R masks, each HxW bool, same size.
        step: subsampling stride in pixels.

    Returns:
        iou: (R, R) float32. containment: (R, R) float32 intersection / smaller area (1.0 when one mask lies
        inside the other). Empty masks overlap nothing.
    """
    if not masks:
        return np.zeros((0, 0), np.float32), np.zeros((0, 0), np.float32)
    flat = np.stack([m[::step, ::step].ravel() for m in masks]).astype(np.float32)
    inter = flat @ flat.T
    area = np.diag(inter).copy()
    union = area[:, None] + area[None, :] - inter
    smaller = np.minimum(area[:, None], area[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
        cont = np.where(smaller > 0, inter / smaller, 0.0)
    return iou.astype(np.float32), cont.astype(np.float32)


def dedupe(scores: np.ndarray, iou: np.ndarray, max_iou: float) -> list[int]:
    """Greedy non-maximum suppression by mask IoU.

    Args:
        scores: (R,) ranking score (higher is better).
        iou: (R, R) pairwise IoU.
        max_iou: a region overlapping a kept one by more than this is dropped.

    Returns:
        Indices of the kept regions, best first.
    """
    kept: list[int] = []
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        if all(iou[i, j] <= max_iou for j in kept):
            kept.append(int(i))
    return kept


@dataclass(frozen=True)
class Scored:
    """A region's assignment to a query (the paper's rule: each region takes its most similar query).

    Attributes:
        region: index of the region.
        query: index of the query (row of the query matrix) it takes.
        score: cosine similarity to that query.
        runner_up: best similarity to the same query among regions that are not the same object, or None.
    """

    region: int
    query: int
    score: float
    runner_up: float | None


def assign(region_descs: np.ndarray, query_descs: np.ndarray, same_object: np.ndarray) -> list[Scored]:
    """Assign every region to its most similar query and find its runner-up.

    Args:
        region_descs: (R, D) unit rows.
        query_descs: (Q, D) unit rows.
        same_object: (R, R) bool, True where two regions are the same object (e.g. a part and its whole);
            those never count as each other's runner-up.

    Returns:
        One Scored per region, by decreasing score.
    """
    if len(region_descs) == 0:
        return []
    sim = region_descs @ query_descs.T  # (R, Q)
    out: list[Scored] = []
    for r in range(sim.shape[0]):
        q = int(np.argmax(sim[r]))
        others = ~same_object[r]
        others[r] = False
        runner = float(sim[others, q].max()) if others.any() else None
        out.append(Scored(r, q, float(sim[r, q]), runner))
    out.sort(key=lambda s: -s.score)
    return out


def accepted(score: float, runner_up: float | None, threshold: float, margin: float) -> bool:
    """The detection rule: similar enough, and clearly better than the runner-up (if any)."""
    return score >= threshold and (runner_up is None or score - runner_up >= margin)


def unit_rows(x: np.ndarray, dim: int | None = None) -> np.ndarray:
    """(D,) or (Q, D) -> (Q, D) float32 rows of unit L2 norm.

    Raises:
        ValueError: wrong shape, non-finite or zero rows.
    """
    a = np.asarray(x, np.float32)
    a = a.reshape(1, -1) if a.ndim == 1 else a
    if a.ndim != 2 or a.shape[0] == 0 or (dim is not None and a.shape[1] != dim):
        raise ValueError(f"descriptors must be (Q, {dim or 'D'}) rows, got shape {np.shape(x)}")
    norms = np.linalg.norm(a, axis=1, keepdims=True)
    if not np.all(np.isfinite(a)) or np.any(norms == 0):
        raise ValueError("descriptors must be finite and non-zero")
    return a / norms


def containment(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over the smaller area of two HxW bool masks (subsampled, overlap_matrices)."""
    _, cont = overlap_matrices([a, b])
    return float(cont[0, 1])
