"""Make benchmarks/data/real_truth.json: the real-footage benchmark's ground truth. Never from a tracker.

Usage: python benchmarks/make_real_truth.py [--sheets DIR]   (after `make bench-data`)

How each truth is made (every parameter below was chosen by looking at the frames, then every sequence
and pair was checked by eye on contact sheets: `python benchmarks/bench_real.py --sheets DIR`):
- box (box.mp4, OpenCV's tracking-tutorial clip: a yellow printed box moved by a hand): colour
  segmentation. HSV hue 15-35 (OpenCV's 0-180 scale), saturation >= 110, value >= 90 (the box's printed
  yellow; the skin, the table and the floor are far less saturated), opened 5x5 (specks), closed 15x15
  (the picture printed on the lid), the largest component's bounding box.
- cup (cup.mp4: a dark bottle turned by a hand in front of a white wall): dark-pixel segmentation.
  Value < 60, or value < 80 with saturation < 90 (the bottle's grey highlights), minus skin-coloured
  pixels (hue <= 25, saturation >= 60, value >= 30: the hand's shadows), opened 9x9 (the arm's shadow
  line), closed 9x9; the largest component plus components >= 3 % of its area within 90 px of it (the
  hand splits the bottle in two), as one bounding box.
- vtest_* (vtest.avi: a static camera over a car park, people walking): background subtraction. The
  background is the per-pixel median of every 8th frame; foreground = max channel difference > 40, opened
  3x3, closed 9x5, components >= 120 px. One person is chosen by hand (the start box below, read off the
  frame) and followed by overlap: on each frame the component with the largest IoU (> 0.3) with the box
  predicted from the last match (constant velocity, smoothed) whose height changed by less than 25 % and
  width by less than 70 % (legs swing) is the person. Frames with no such component (the person split by
  the lamp post, or touching another person) are linearly interpolated between the matches on either
  side (at most `MAX_GAP` frames); each sequence ends before the person meets someone for good. For
  vtest_exit the person walks out of the left edge: frames after the last match near the edge are absent.
- *_occluded: the same clip with a synthetic occluder (documented, seeded, so re-detection can be
  measured): over frames [start, stop) a rectangle covering the union of the truth boxes there (grown 16
  px) is filled with a seeded crop of another photograph (building.jpg); the target is fully hidden, so
  the truth there is absent.
- pairs: template cut from one picture, truth box in the other. graf1 -> graf3: the corners of the cut
  mapped by the homography OpenCV ships (H1to3p.xml), bounding box. box.png -> box_in_scene.png and
  leuvenA -> leuvenB: a homography from SIFT matches (ratio 0.75, RANSAC 5 px) between the template and
  the scene, corners mapped, bounding box, the outline checked by eye on the sheet. Video-frame pairs: the
  template is the truth box of an early frame, the truth the segmentation box of a later frame. Absent
  pairs: the object is not in the scene at all (checked by eye), truth null.

Split (chosen before any tracker ran on this set, written into the JSON): dev = box, cup, vtest_jacket,
box_occluded and pairs box_in_scene, graf_chicken, cup_frames, absent_box_in_graf; heldout =
vtest_walkaway, vtest_exit, cup_occluded and pairs leuven_gable, box_frames, absent_cup_in_box,
absent_graf_in_leuven.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from server.pipeline.track import iou
from server.pipeline.types import Box

sys.path.insert(0, str(Path(__file__).resolve().parent))

from real_footage import TRUTH_FILE, data_dir, read_image, read_video, sha256, write_sheets

MAX_GAP = 8  # frames: the longest run the vtest person may be interpolated over (the lamp post)
FILES = ["box.mp4", "cup.mp4", "vtest.avi", "building.jpg", "box.png", "box_in_scene.png", "graf1.png"]
FILES += ["graf3.png", "H1to3p.xml", "leuvenA.jpg", "leuvenB.jpg"]


def _components_box(mask: np.ndarray, min_frac: float, near_px: int) -> list[int] | None:
    """Bounding box of the largest component plus those >= min_frac of its area within near_px of it."""
    n, _, st, _ = cv2.connectedComponentsWithStats(mask)
    if n < 2:
        return None
    k0 = 1 + int(np.argmax(st[1:, 4]))
    x, y, w, h = st[k0, :4]
    box = [x, y, x + w, y + h]
    for k in range(1, n):
        a, b, c, d = st[k, :4]
        if k == k0 or st[k, 4] < min_frac * st[k0, 4]:
            continue
        if (
            a < box[2] + near_px
            and a + c > box[0] - near_px
            and b < box[3] + near_px
            and b + d > box[1] - near_px
        ):
            box = [min(box[0], a), min(box[1], b), max(box[2], a + c), max(box[3], b + d)]
    return [int(v) for v in box]


def _morph(mask: np.ndarray, open_px: tuple[int, int], close_px: tuple[int, int]) -> np.ndarray:
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones(open_px, np.uint8))
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones(close_px, np.uint8))


def yellow_box(rgb: np.ndarray) -> list[int] | None:
    """The printed yellow box of box.mp4 (see the module docstring)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, np.array((15, 110, 90)), np.array((35, 255, 255)))
    return _components_box(_morph(mask, (5, 5), (15, 15)), 1.0, 0)


def dark_bottle(rgb: np.ndarray) -> list[int] | None:
    """The dark bottle of cup.mp4 (see the module docstring)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    dark = cv2.inRange(hsv, np.array((0, 0, 0)), np.array((180, 255, 60)))
    dark |= cv2.inRange(hsv, np.array((0, 0, 0)), np.array((180, 90, 80)))
    dark &= ~cv2.inRange(hsv, np.array((0, 60, 30)), np.array((25, 255, 255)))
    return _components_box(_morph(dark, (9, 9), (9, 9)), 0.03, 90)


def _iou(a: list[float], b: list[float]) -> float:
    return iou(Box(*a), Box(*b))


def vtest_blobs(frames: list[np.ndarray]) -> list[list[list[int]]]:
    """Foreground components (XYXY) of each vtest frame against the median background."""
    background = np.median(np.stack(frames[::8]), axis=0).astype(np.uint8)
    out = []
    for f in frames:
        mask = (cv2.absdiff(f, background).max(axis=2) > 40).astype(np.uint8) * 255
        st = cv2.connectedComponentsWithStats(_morph(mask, (3, 3), (9, 5)))[2]
        out.append([[x, y, x + w, y + h] for x, y, w, h, a in st[1:] if a >= 120])
    return out


def follow_person(blobs: list, start: int, box: list[int], stop: int) -> list[list[float] | None]:
    """The chosen person's box on frames start..stop-1 by overlap with the predicted box; unmatched frames
    None (interpolated later)."""
    prev, vel = [float(v) for v in box], np.zeros(4)
    out: list[list[float] | None] = [list(prev)]
    for i in range(start + 1, stop):
        pred = [p + v for p, v in zip(prev, vel, strict=True)]
        best = max(blobs[i], key=lambda c: _iou(c, pred), default=None)
        ok = best is not None and _iou(best, pred) > 0.3
        if ok:
            dh = (best[3] - best[1]) / (prev[3] - prev[1])
            dw = (best[2] - best[0]) / (prev[2] - prev[0])
            ok = 0.8 < dh < 1.25 and 0.6 < dw < 1.7
        if ok:
            vel = 0.7 * vel + 0.3 * (np.array(best, float) - np.array(prev))
            prev = [float(v) for v in best]
            out.append(list(prev))
        else:
            prev = pred
            out.append(None)
    return out


def interpolate(boxes: list[list[float] | None], max_gap: int = MAX_GAP) -> list[list[float] | None]:
    """Linear interpolation over interior runs of None up to max_gap long; ValueError for a longer run."""
    out = list(boxes)
    known = [i for i, b in enumerate(boxes) if b is not None]
    for a, b in itertools.pairwise(known):
        if b - a - 1 > max_gap:
            raise ValueError(f"a gap of {b - a - 1} frames after frame {a}: too long to interpolate")
        for k in range(a + 1, b):
            w = (k - a) / (b - a)
            out[k] = [round((1 - w) * p + w * q, 1) for p, q in zip(boxes[a], boxes[b], strict=True)]
    return out


def occluder(truth: list, start: int, stop: int, size: tuple[int, int], seed: int) -> dict:
    """An occluder spec covering the union of truth[start:stop] grown 16 px, clipped to the WxH frame."""
    boxes = np.array([b for b in truth[start:stop] if b is not None])
    x0, y0 = np.maximum(boxes[:, :2].min(axis=0) - 16, 0)
    x1, y1 = np.minimum(boxes[:, 2:].max(axis=0) + 16, size)
    box = [int(x0), int(y0), int(x1), int(y1)]
    return {"start": start, "stop": stop, "box": box, "texture": "building.jpg", "seed": seed}


def _seq(name: str, split: str, file: str, start: int, truth: list, fps: float, occ: dict | None = None):
    return {
        "name": name,
        "split": split,
        "file": file,
        "start": start,
        "fps": fps,
        "occluder": occ,
        "truth": truth,
    }


def video_sequences(root: Path) -> list[dict]:
    box = [yellow_box(f) for f in read_video(root / "box.mp4")]
    cup = [dark_bottle(f) for f in read_video(root / "cup.mp4")]
    frames = list(read_video(root / "vtest.avi"))
    blobs = vtest_blobs(frames)
    jacket = interpolate(follow_person(blobs, 180, [498, 224, 532, 312], 297))
    walkaway = interpolate(follow_person(blobs, 60, [616, 235, 650, 341], 158))
    exiting = follow_person(blobs, 180, [363, 212, 399, 292], 310)
    last = max(i for i, b in enumerate(exiting) if b is not None)
    exiting = interpolate(exiting[: last + 1]) + [None] * (len(exiting) - last - 1)
    occ_box = occluder(box, 150, 210, (640, 480), seed=11)
    occ_cup = occluder(cup, 120, 160, (640, 480), seed=12)
    hidden_box = [None if 150 <= k < 210 else b for k, b in enumerate(box)]
    hidden_cup = [None if 120 <= k < 160 else b for k, b in enumerate(cup)]
    return [
        _seq("box", "dev", "box.mp4", 0, box, 30.0),
        _seq("cup", "dev", "cup.mp4", 0, cup, 30.0),
        _seq("vtest_jacket", "dev", "vtest.avi", 180, jacket, 10.0),
        _seq("box_occluded", "dev", "box.mp4", 0, hidden_box, 30.0, occ_box),
        _seq("vtest_walkaway", "heldout", "vtest.avi", 60, walkaway, 10.0),
        _seq("vtest_exit", "heldout", "vtest.avi", 180, exiting, 10.0),
        _seq("cup_occluded", "heldout", "cup.mp4", 0, hidden_cup, 30.0, occ_cup),
    ]


def sift_homography(template: np.ndarray, scene: np.ndarray) -> np.ndarray:
    """Template -> scene homography from SIFT matches (ratio 0.75, RANSAC 5 px)."""
    sift = cv2.SIFT_create()
    ka, da = sift.detectAndCompute(cv2.cvtColor(template, cv2.COLOR_RGB2GRAY), None)
    kb, db = sift.detectAndCompute(cv2.cvtColor(scene, cv2.COLOR_RGB2GRAY), None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(da, db, k=2) if m.distance < 0.75 * n.distance]
    src = np.float32([ka[m.queryIdx].pt for m in good])
    dst = np.float32([kb[m.trainIdx].pt for m in good])
    h, _ = cv2.findHomography(src, dst, cv2.RANSAC, 5.0)
    return h


def mapped_box(h: np.ndarray, box: list[int], size: tuple[int, int]) -> list[float]:
    """Bounding box of box's corners mapped by homography h, clipped to the WxH scene."""
    x0, y0, x1, y1 = box
    corners = np.float32([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]).reshape(-1, 1, 2)
    p = cv2.perspectiveTransform(corners, h).reshape(-1, 2)
    lo, hi = np.maximum(p.min(axis=0), 0), np.minimum(p.max(axis=0), size)
    return [round(float(v), 1) for v in (*lo, *hi)]


def _pair(name: str, split: str, template: dict, scene: dict, truth: list | None) -> dict:
    return {"name": name, "split": split, "template": template, "scene": scene, "truth": truth}


def pairs(root: Path, seqs: list[dict]) -> list[dict]:
    box_png, scene = read_image(root / "box.png"), read_image(root / "box_in_scene.png")
    h_box = sift_homography(box_png, scene)
    whole = [0, 0, box_png.shape[1], box_png.shape[0]]
    fs = cv2.FileStorage(str(root / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
    h_graf = fs.getNode("H13").mat()
    chicken = [440, 150, 690, 520]  # the cartoon chicken right of centre in graf1, read off the picture
    gable = [262, 160, 420, 395]  # the stepped-gable house in the middle of leuvenA
    la, lb = read_image(root / "leuvenA.jpg"), read_image(root / "leuvenB.jpg")
    crop = la[gable[1] : gable[3], gable[0] : gable[2]]
    h_leuven = sift_homography(crop, lb)
    truth = {s["name"]: s["truth"] for s in seqs}
    cup0, box0 = truth["cup"][0], truth["box"][0]
    return [
        _pair("box_in_scene", "dev", {"file": "box.png"}, {"file": "box_in_scene.png"},
              mapped_box(h_box, whole, (scene.shape[1], scene.shape[0]))),
        _pair("graf_chicken", "dev", {"file": "graf1.png", "box": chicken}, {"file": "graf3.png"},
              mapped_box(h_graf, chicken, (800, 640))),
        _pair("cup_frames", "dev", {"file": "cup.mp4", "frame": 0, "box": cup0},
              {"file": "cup.mp4", "frame": 150}, truth["cup"][150]),
        _pair("absent_box_in_graf", "dev", {"file": "box.png"}, {"file": "graf3.png"}, None),
        _pair("leuven_gable", "heldout", {"file": "leuvenA.jpg", "box": gable}, {"file": "leuvenB.jpg"},
              mapped_box(h_leuven, [0, 0, crop.shape[1], crop.shape[0]], (lb.shape[1], lb.shape[0]))),
        _pair("box_frames", "heldout", {"file": "box.mp4", "frame": 0, "box": box0},
              {"file": "box.mp4", "frame": 300}, truth["box"][300]),
        _pair("absent_cup_in_box", "heldout", {"file": "cup.mp4", "frame": 0, "box": cup0},
              {"file": "box.mp4", "frame": 200}, None),
        _pair("absent_graf_in_leuven", "heldout", {"file": "graf1.png", "box": chicken},
              {"file": "leuvenB.jpg"}, None),
    ]  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sheets", metavar="DIR", help="also write contact sheets of the truth there")
    args = parser.parse_args()
    root = data_dir()
    seqs = video_sequences(root)
    truth = {
        "about": "made by benchmarks/make_real_truth.py (its docstring says how); XYXY pixels, null = absent",
        "files": {name: sha256(root / name) for name in FILES},
        "sequences": seqs,
        "pairs": pairs(root, seqs),
    }
    TRUTH_FILE.parent.mkdir(parents=True, exist_ok=True)
    TRUTH_FILE.write_text(json.dumps(truth, separators=(",", ":")) + "\n")
    for s in seqs:
        absent = sum(b is None for b in s["truth"])
        print(f"{s['name']}: {len(s['truth'])} frames ({absent} absent), {s['split']}")
    if args.sheets:
        for p in write_sheets(truth, root, Path(args.sheets)):
            print(f"sheet {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
