"""Geometric template matching: cost (SIFT vs ORB) and found/absent on real photo and video pairs.

Data: Debian's opencv-doc examples (tests/pipeline/opencv_data.py finds or installs them).
- box.png in box_in_scene.png: truth from six hand-checked correspondences (opencv_data.BOX_CORRESPONDENCES).
- a 300x300 crop of graf1.png in graf3.png: truth from the package's true homography H1to3p.xml.
- Megamind.avi, a later frame of the same shot: the man's head cut from frame 120, looked for in frame 150
  (truth: a head box drawn by hand and checked on the frame); the woman's head from frame 30 in frame 180
  (another shot, closer, another expression).
- box.mp4 and cup.mp4 (the package's html/ folder, gzipped; the issue's hand-held box and dark bottle): the
  object cut from frame 0 and looked for in later frames (the box moved and turned; the bottle tilted, and
  farther away). Truth: colour segmentation checked by eye (opencv_data.BOX_MP4 / CUP_MP4).
- absent: box.png in six other opencv-doc photos; the man's head in frame 45 and the woman's in frame 225;
  the box video's box in a bottle frame and the bottle in a box frame (none of them is there).

Table 1: time per call, median of --repeat: the template's keypoints (once per query), one whole frame's
match (frame keypoints + ratio test + RANSAC) and template_match.confirm on the true box (the box grown by
25 % searched), per method. Table 2: per pair, geometry alone (SIFT and ORB: IoU
with the truth, inliers, confidence; "-" = no accepted match), the full template query
(template_match.TemplateFinder with the real models: evidence, IoU, score) and the rule before issue 11
(Detector.detect: the best region over threshold and margin). A pair with truth "absent" is right when there
is no box.

Usage: python benchmarks/bench_geometry.py [--repeat N] [--no-models] [--config PATH]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.pipeline.geometry import GeometryMatcher
from server.pipeline.template_match import TemplateFinder, confirm
from server.pipeline.track import iou as box_iou
from server.pipeline.types import Box, Frame, Template
from tests.pipeline import opencv_data

# Megamind.avi heads, XYXY px, drawn by hand on the frames (hair included, neck excluded).
MAN_120 = (345, 25, 570, 350)
MAN_150 = Box(385, 20, 615, 375)
WOMAN_30 = (180, 45, 385, 335)
WOMAN_180 = Box(200, 15, 420, 335)
GRAF_CROP = (250, 150, 550, 450)


def _crop(img: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = box
    return np.ascontiguousarray(img[y0:y1, x0:x1])


def pairs(data: Path) -> list[tuple[str, np.ndarray, np.ndarray, Box | None]]:
    """(name, template, scene, truth box or None when absent)."""
    rd = opencv_data.read_rgb
    box = rd(data / "box.png")
    g1, g3 = rd(data / "graf1.png"), rd(data / "graf3.png")
    x0, y0, x1, y1 = GRAF_CROP
    quad = cv2.perspectiveTransform(
        np.float32([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])[None], opencv_data.graf_homography(data)
    )[0]
    graf_truth = Box(*quad.min(axis=0).tolist(), *quad.max(axis=0).tolist()).clipped(800, 640)
    mm = opencv_data.video_frames(data, "Megamind.avi", {30, 45, 120, 150, 180, 225})
    man, woman = _crop(mm[120], MAN_120), _crop(mm[30], WOMAN_30)
    out = [
        ("box -> box_in_scene", box, rd(data / "box_in_scene.png"), opencv_data.box_truth((324, 223))),
        ("graf1 crop -> graf3", _crop(g1, GRAF_CROP), g3, graf_truth),
        ("Megamind man f120 -> f150", man, mm[150], MAN_150),
        ("Megamind woman f30 -> f180", woman, mm[180], WOMAN_180),
    ]
    out += _video_pairs(data)
    out += [(f"box -> {s} (absent)", box, rd(data / s), None) for s in opencv_data.NEGATIVE_SCENES]
    out += [
        ("Megamind man f120 -> f45 (absent)", man, mm[45], None),
        ("Megamind woman f30 -> f225 (absent)", woman, mm[225], None),
    ]
    return out


def _video_pairs(data: Path) -> list[tuple[str, np.ndarray, np.ndarray, Box | None]]:
    """The hand-held box and bottle videos: frame 0's object in later frames, and in the other video."""
    out, firsts = [], {}
    for name, boxes in (("box", opencv_data.BOX_MP4), ("cup", opencv_data.CUP_MP4)):
        fr = opencv_data.video_frames(data, f"{name}.mp4", set(boxes))
        tpl = _crop(fr[0], boxes[0])
        firsts[name] = (tpl, fr)
        out += [(f"{name}.mp4 f0 -> f{i}", tpl, fr[i], Box(*boxes[i])) for i in sorted(boxes) if i]
    out.append(("box.mp4 f0 -> cup.mp4 f162 (absent)", firsts["box"][0], firsts["cup"][1][162], None))
    out.append(("cup.mp4 f0 -> box.mp4 f300 (absent)", firsts["cup"][0], firsts["box"][1][300], None))
    return out


def _median_ms(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


COST_PAIRS = ("box -> box_in_scene", "graf1 crop -> graf3", "box.mp4 f0 -> f300")


def cost_table(items: list, repeat: int) -> list[str]:
    """Table 1 rows: template keypoints, a whole-frame match and a confirm() on the true box, ms."""
    rows = [
        "| pair | frame px | method | template kp | template ms | frame match ms | confirm ms | inliers |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, tpl, scene, truth in (it for it in items if it[0] in COST_PAIRS):
        for method in ("sift", "orb"):
            m = GeometryMatcher(method=method)
            feats = m.features(tpl)
            t_ms = _median_ms(lambda m=m, t=tpl: m.features(t), repeat)
            f_ms = _median_ms(lambda m=m, f=feats, s=scene: m.match(f, s), repeat)
            c_ms = _median_ms(lambda m=m, f=feats, s=scene, b=truth: confirm(m, f, s, b), repeat)
            r = m.match(feats, scene)
            size = f"{scene.shape[1]}x{scene.shape[0]}"
            rows.append(
                f"| {name} | {size} | {method} | {feats.keypoints(method)} | {t_ms:.1f} | {f_ms:.1f} "
                f"| {c_ms:.1f} | {r.inliers if r else 0} |"
            )
    return rows


def _verdict(box: Box | None, truth: Box | None) -> str:
    if truth is None:
        return "no box (right)" if box is None else "BOX (wrong)"
    if box is None:
        return "no box (missed)"
    iou = box_iou(box, truth)
    return f"IoU {iou:.2f} ({'found' if iou >= 0.5 else 'wrong place'})"


def _geo_cell(tpl: np.ndarray, scene: np.ndarray, truth: Box | None, method: str) -> str:
    m = GeometryMatcher(method=method)
    r = m.match(m.features(tpl), scene)
    if not m.accepted(r):
        return "-" if truth is not None else "no box (right)"
    return f"{_verdict(r.box, truth)}, {r.inliers} inl, {r.confidence:.3f}"  # type: ignore[union-attr]


def found_table(items: list, models: bool, config: str | None) -> list[str]:
    """Table 2 rows: geometry alone, the full template query and the rule before, per pair."""
    rows = [
        "| pair | geometry SIFT | geometry ORB | template query (issue 11) | ms | before (DINO best region) |"
    ]
    rows.append("|---|---|---|---|---|---|")
    finder = None
    if models:
        from server.factory import build_detector
        from server.settings import load_settings

        finder = TemplateFinder(build_detector(load_settings(config)), GeometryMatcher(method="sift"))
    for name, tpl, scene, truth in items:
        sift, orb = _geo_cell(tpl, scene, truth, "sift"), _geo_cell(tpl, scene, truth, "orb")
        now = before = ms = "(no models)"
        if finder is not None:
            finder.reset()
            frame = Frame(scene, 0, 0.0)
            t0 = time.perf_counter()
            ans = finder.find(frame, finder.encode(Template(tpl)))
            ms = f"{(time.perf_counter() - t0) * 1e3:.0f}"
            now = f"{_verdict(ans.box, truth)}, {ans.evidence}, {ans.score:.2f}"
            found = finder.detector.detect(frame, finder.detector.encode_template(Template(tpl)).queries())
            before = _verdict(found[0].box if found else None, truth)
            before += f", {found[0].score:.2f}" if found else ""
        rows.append(f"| {name} | {sift} | {orb} | {now} | {ms} | {before} |")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed calls per cell (median)")
    ap.add_argument("--no-models", action="store_true", help="geometry only (no SAM/DINO)")
    ap.add_argument("--config", help="settings YAML")
    args = ap.parse_args()
    try:
        data = opencv_data.opencv_data_dir()
    except BaseException as exc:  # pytest.fail raises an Exception subclass outside pytest
        print(f"bench_geometry: error: {exc}", file=sys.stderr)
        return 2
    items = pairs(data)
    usac = hasattr(cv2, "USAC_MAGSAC")
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads, USAC MAGSAC++ {usac}")
    print()
    print("\n".join(cost_table(items, max(1, args.repeat))))
    print()
    print("\n".join(found_table(items, not args.no_models, args.config)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
