"""`tar-gcs detect IMAGE (--template IMAGE | --click X,Y | --box X0,Y0,X1,Y1 | --text WORDS) [--json]
[--config PATH]`.

Prints one JSON object on stdout: `{"box": [x0, y0, x1, y1] | null, "score": float, "mask_area": int}`.

What the fields mean:
- `--click` / `--box`: the query is on IMAGE itself. `box` is the tight box of the mask SAM finds from that
  prompt (XYXY pixels, x1/y1 exclusive), `mask_area` its size in pixels, and `score` SAM's predicted IoU of
  that mask (0..1: how confident the segmenter is in the mask; 0.0 when SAM found nothing inside a box and
  the box itself stands in).
- `--template`: the template's object is searched in IMAGE by local-feature geometry (SIFT keypoints and a
  RANSAC homography) and by DINO appearance (server.pipeline.template_match states the rule). Four more
  fields: `evidence` ("geometry", "appearance" or "none"), `reason` (one line: what each kind of evidence
  found), `similarity` (DINO cosine similarity of the answered or best refused region, or null) and `inliers`
  (geometric inliers, 0 without a placement). `score` is the combined confidence in 0..1: the geometric
  confidence (a lower bound on the probability that the match is not chance) when geometry answers, else the
  DINO similarity. `box` is the projected template object (also where it is partly covered) or the
  region's box; when the object is not found `box` is null, `mask_area` 0, and `score` the best similarity
  of the regions that could have been answers. Not finding the object is a result, not an error: exit 0.
- `--text`: needs a CLIP checkpoint (`models.clip_dir`, the torch extra). SAM's regions of the whole
  image are scored by CLIP against the words (server.pipeline.torch_backend.text states the rule); `box`
  is the answer's mask box, `score` CLIP's probability that the region is the named object (0..1), and
  `reason` says why when there is no answer (`box` null, `score` the best region's probability; exit 0).
  Without `models.clip_dir` the query is refused (exit 2, the line names the setting).

Without `--json` a short human-readable line also goes to stderr. Bad input (unreadable image or template,
a click outside the image, an empty box, a bad number, a missing model, a bad config) -> one line on stderr,
exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from server.pipeline.errors import PipelineError, QueryError, one_line


def register(parser: argparse.ArgumentParser) -> None:
    """Add the detect command's arguments."""
    parser.add_argument("image", metavar="IMAGE", help="the picture to search (any format OpenCV reads)")
    query = parser.add_mutually_exclusive_group(required=True)
    query.add_argument("--template", metavar="IMAGE", help="a picture of the object to find in IMAGE")
    query.add_argument("--click", metavar="X,Y", help="a point on the object in IMAGE, pixels")
    query.add_argument("--box", metavar="X0,Y0,X1,Y1", help="a box around the object in IMAGE, XYXY pixels")
    query.add_argument("--text", metavar="WORDS", help='words naming it, e.g. "a red car" (CLIP)')
    parser.add_argument("--json", action="store_true", help="only the JSON object (no summary on stderr)")
    parser.add_argument("--config", metavar="PATH", help="settings YAML (default: built-in defaults + env)")


def run(args: argparse.Namespace) -> int:
    """Run the command. Returns the exit code (0 ok, 2 bad input)."""
    try:
        result = _detect(args)
    except (PipelineError, ValueError) as exc:
        print(f"tar-gcs detect: error: {one_line(exc)}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    if not args.json:
        found = f"box {result['box']}" if result["box"] is not None else "nothing found"
        why = f" ({result['reason']})" if "reason" in result else ""
        print(f"{found}, score {result['score']:.3f}, mask {result['mask_area']} px{why}", file=sys.stderr)
    return 0


def _detect(args: argparse.Namespace) -> dict:
    from server.pictures import read_picture_file
    from server.pipeline.types import Box, Click, Frame, Template, Text
    from server.settings import load_settings

    settings = load_settings(args.config)
    image = read_image(args.image, "image")
    query: Click | Box | Template | Text
    if args.text is not None:
        query = Text(args.text)
        query.validate()  # before any model loads
        from server.pipeline.text_query import require_text_backend

        require_text_backend(settings.models.clip_dir)
    elif args.click is not None:
        x, y = parse_numbers(args.click, 2, "--click")
        query = Click(x, y)
        query.validate(image.shape[1], image.shape[0])
    elif args.box is not None:
        query = Box(*parse_numbers(args.box, 4, "--box"))
        query.validate(image.shape[1], image.shape[0])
    else:
        limit = int(settings.server.template_max_mpx * 1e6)  # refused from the header (server/pictures.py)
        query = Template(read_picture_file(args.template, "template", max_pixels=limit))
        query.validate()

    from server.factory import build_detector

    detector = build_detector(settings)
    frame = Frame(image, 0, 0.0)
    if isinstance(query, Text):
        from server.pipeline.text_query import TextNotFoundError

        try:
            enc = detector.encode(frame, query)
        except TextNotFoundError as exc:  # not there: a result, not an error
            return {**_result(None, exc.probability, 0), "reason": str(exc)}
        area = enc.mask.area if enc.mask is not None else 0
        return {**_result(enc.box, enc.score, area), "reason": "found"}
    if not isinstance(query, Template):
        enc = detector.encode(frame, query)
        area = enc.mask.area if enc.mask is not None else 0
        return _result(enc.box, enc.score, area)
    from server.pipeline.geometry import GeometryMatcher
    from server.pipeline.template_match import TemplateFinder

    # SIFT on the one picture: "auto" would switch to ORB only to keep up with a video's frame rate.
    finder = TemplateFinder(detector, GeometryMatcher(method="sift"))
    answer = finder.find(frame, finder.encode(query))
    out = _result(answer.box, answer.score, answer.mask.area if answer.mask is not None else 0)
    sim = None if answer.similarity is None else round(float(answer.similarity), 4)
    n = answer.geo.inliers if answer.geo is not None else 0
    return {**out, "evidence": answer.evidence, "reason": answer.reason, "similarity": sim, "inliers": n}


def _result(box: object, score: float, area: int) -> dict:
    coords = None if box is None else [round(v, 1) for v in box.as_list()]  # type: ignore[attr-defined]
    return {"box": coords, "score": round(float(score), 4), "mask_area": int(area)}


def read_image(path: str, what: str) -> np.ndarray:
    """Read a picture as HxWx3 uint8 RGB.

    Raises:
        QueryError: the file is missing or not an image OpenCV can decode.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise QueryError(f"cannot read {what} {path}: no such file")
    data = np.fromfile(str(p), dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise QueryError(f"cannot read {what} {path}: not an image OpenCV can decode")
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def parse_numbers(text: str, n: int, flag: str) -> list[float]:
    """'1,2' -> [1.0, 2.0], exactly n finite numbers.

    Raises:
        QueryError: wrong count or not numbers.
    """
    parts = [s.strip() for s in text.split(",")]
    try:
        values = [float(s) for s in parts]
    except ValueError:
        values = []
    if len(values) != n or not all(np.isfinite(values)):
        names = "X,Y" if n == 2 else "X0,Y0,X1,Y1"
        raise QueryError(f"{flag} expects {names} ({n} numbers separated by commas), got {text!r}")
    return values
