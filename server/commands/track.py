"""`tar-gcs track SOURCE (--click X,Y | --box X0,Y0,X1,Y1 | --template IMAGE | --text WORDS)...
[--redetect LEVEL] [--jsonl PATH] [--out VIDEO.mp4] [--fast] [--max-frames N] [--config PATH]`.

The queries (the flags repeat: several queries) apply to the first frame. A file is paced at its own rate
like a live stream (frames dropped when processing falls behind) unless --fast (every frame, as fast as
possible; a click's or template's acquisition on the first frame is awaited, a box is tracked at
once, the rest of the slow path runs beside it as live). --jsonl: one TrackState.to_json() object per
processed frame, flushed per line. --out: the annotated video (box, state, score), H.264 mp4. A summary
goes to stdout.

Bad input (click outside the frame, empty box, unreadable template or source, missing model, bad config)
-> one line on stderr, exit code 2. Outputs are written under temporary names and renamed at the end;
on any error they are deleted, so nothing half-written is left.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections import defaultdict
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from server.pipeline.errors import PipelineError, QueryError, one_line

if TYPE_CHECKING:
    from server.pipeline.types import Query


class _AppendQuery(argparse.Action):
    """Keeps --click/--box/--template in the order given, as (kind, text)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        items = list(getattr(namespace, self.dest, None) or [])
        items.append((option_string.lstrip("-"), values))
        setattr(namespace, self.dest, items)


def register(parser: argparse.ArgumentParser) -> None:
    """Add the track command's arguments."""
    parser.add_argument("source", metavar="SOURCE", help="video file, rtsp:// URL or camera index")
    for flag, meta, text in (
        ("--click", "X,Y", "a point on the object in the first frame, pixels"),
        ("--box", "X0,Y0,X1,Y1", "a box around the object in the first frame, XYXY pixels"),
        ("--template", "IMAGE", "a picture of the object"),
        ("--text", "WORDS", 'words naming the object, e.g. "a red car" (needs models.clip_dir)'),
    ):
        parser.add_argument(flag, metavar=meta, dest="queries", action=_AppendQuery, help=text)
    parser.add_argument("--redetect", choices=["auto", "operator", "tracker"], help="re-detection level")
    parser.add_argument("--jsonl", metavar="PATH", help="write one JSON object per processed frame")
    parser.add_argument("--out", metavar="VIDEO.mp4", help="write the annotated video")
    parser.add_argument("--fast", action="store_true", help="every frame, as fast as possible (files)")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N processed frames")
    parser.add_argument("--config", metavar="PATH", help="settings YAML (default: built-in defaults + env)")


def run(args: argparse.Namespace) -> int:
    """Run the command. Returns the exit code (0 ok, 1 failure while running, 2 bad input)."""
    outputs = _Outputs(args.jsonl, args.out)
    try:
        summary = _track(args, outputs)
    except (PipelineError, ValueError, OSError) as exc:
        outputs.discard()
        print(f"tar-gcs track: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BaseException:
        outputs.discard()
        raise
    outputs.commit()
    print(summary)
    return 0


def _queries(args: argparse.Namespace, max_pixels: int, clip_dir: object = None) -> list[Query]:
    from server.commands.detect import parse_numbers
    from server.pictures import read_picture_file
    from server.pipeline.types import Box, Click, Template, Text

    if not args.queries:
        raise QueryError(
            "give at least one query: --click X,Y, --box X0,Y0,X1,Y1, --template IMAGE or --text WORDS"
        )
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames must be >= 1 (got {args.max_frames})")
    out: list[Query] = []
    for kind, text in args.queries:
        if kind == "click":
            out.append(Click(*parse_numbers(text, 2, "--click")))
        elif kind == "box":
            out.append(Box(*parse_numbers(text, 4, "--box")))
        elif kind == "text":
            from server.pipeline.text_query import require_text_backend

            require_text_backend(clip_dir)
            words = Text(text)
            words.validate()  # before any model loads
            out.append(words)
        else:
            template = Template(read_picture_file(text, "template", max_pixels=max_pixels))
            template.validate()
            out.append(template)
    return out


def _track(args: argparse.Namespace, outputs: _Outputs) -> str:
    from server.factory import build_track_session
    from server.pipeline.errors import SourceError
    from server.pipeline.source import open_source
    from server.pipeline.types import Box, Click
    from server.settings import load_settings

    started = time.monotonic()
    overrides = {"vision": {"redetect": args.redetect}} if args.redetect else {}
    settings = load_settings(args.config, **overrides)
    queries = _queries(args, int(settings.server.template_max_mpx * 1e6), settings.models.clip_dir)
    source = open_source(args.source, paced=not args.fast)
    # the models first: a missing file is said before any work
    with source, build_track_session(settings) as session:
        first = source.read(timeout_s=10.0)
        if first is None:
            raise SourceError(f"no frame came from {args.source}")
        for q in queries:
            if isinstance(q, Click | Box):
                q.validate(first.width, first.height)
        rate = float(getattr(source, "frame_rate", 30.0) or 30.0)
        outputs.open(first.width, first.height, rate)
        session.set_queries(queries)
        stats = _loop(session, source, first, outputs, args.max_frames, rate, args.fast)
        error = session.error
        stats["dropped"] = source.stats().dropped
    stats["wall_s"] = time.monotonic() - started
    return _summary(stats, error)


def _loop(
    session: Any,
    source: Any,
    first: Any,
    outputs: _Outputs,
    max_frames: int | None,
    rate: float,
    fast: bool,
) -> dict:
    """Feed frames to the session until the end, --max-frames or Ctrl-C; time per state in source s."""
    from server.pipeline.types import TrackStatus

    in_state: defaultdict[str, float] = defaultdict(float)
    frames, last, state, frame = 0, None, None, first
    t_first = first.t
    try:
        while frame is not None:
            state = session.update(frame)
            if fast and frames == 0 and state.state == TrackStatus.ACQUIRING:
                session.wait_worker()  # offline, a click or template: no live clock, await its acquisition
            outputs.write(frame, state)
            if last is not None:
                in_state[last.state.value] += max(0.0, state.t - last.t)
            last, frames = state, frames + 1
            if max_frames is not None and frames >= max_frames:
                break
            frame = _next(source)
    except KeyboardInterrupt:
        pass  # an operator stopping a live stream keeps what was written
    if last is not None:
        in_state[last.state.value] += 1.0 / rate
    span = (last.t - t_first) if last is not None else 0.0
    return {
        "frames": frames,
        "in_state": dict(in_state),
        "redetections": last.redetections if last else 0,
        "span_s": span,
    }


def _next(source: Any) -> Any:
    """The next frame; None only at the end of a file (a live source reconnects by itself: keep waiting)."""
    while True:
        frame = source.read(timeout_s=1.0)
        if frame is not None or getattr(source, "eof", False):
            return frame


def _summary(stats: dict, error: str | None) -> str:
    wall = stats["wall_s"]
    states = ", ".join(f"{k} {v:.2f}s" for k, v in sorted(stats["in_state"].items())) or "-"
    lines = [
        f"frames {stats['frames']} (dropped by pacing {stats['dropped']}), "
        f"{stats['frames'] / wall if wall > 0 else 0.0:.1f} fps over {wall:.2f} s wall "
        f"({stats['span_s'] / wall if wall > 0 else 0.0:.2f}x real time incl. start-up)",
        f"time in state: {states}",
        f"re-detections: {stats['redetections']}",
    ]
    if error:
        lines.append(f"last worker error: {error}")
    return "\n".join(lines)


class _Outputs:
    """The --jsonl and --out files, written under temporary names until `commit`."""

    def __init__(self, jsonl: str | None, video: str | None) -> None:
        self.jsonl = Path(jsonl) if jsonl else None
        self.video = Path(video) if video else None
        self._jsonl_f: Any = None
        self._container: Any = None
        self._stream: Any = None
        self._fps = 30
        self._t0: float | None = None
        self._last_pts = -1

    @staticmethod
    def _tmp(path: Path) -> Path:
        return path.with_name(f".{path.name}.part")

    def open(self, width: int, height: int, fps: float) -> None:
        import av

        if self.jsonl is not None:
            self._jsonl_f = self._tmp(self.jsonl).open("w", encoding="utf-8")
        if self.video is not None:
            self._fps = max(1, round(fps))
            self._container = av.open(str(self._tmp(self.video)), mode="w", format="mp4")
            stream = self._container.add_stream("libx264", rate=self._fps)
            stream.width, stream.height = width - width % 2, height - height % 2
            stream.pix_fmt = "yuv420p"
            stream.options = {"preset": "ultrafast", "crf": "23"}
            self._stream = stream

    def write(self, frame: Any, state: Any) -> None:
        if self._jsonl_f is not None:
            self._jsonl_f.write(json.dumps(state.to_json()) + "\n")
            self._jsonl_f.flush()
        if self._stream is not None:
            self._write_video(frame, state)

    def _write_video(self, frame: Any, state: Any) -> None:
        import av

        image = _annotate(frame.image, state)[: self._stream.height, : self._stream.width]
        if self._t0 is None:
            self._t0 = frame.t
        pts = max(self._last_pts + 1, round((frame.t - self._t0) * self._fps))
        self._last_pts = pts
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        vf.pts, vf.time_base = pts, Fraction(1, self._fps)
        for packet in self._stream.encode(vf):
            self._container.mux(packet)

    def _close(self) -> None:
        if self._jsonl_f is not None:
            self._jsonl_f.close()
        if self._container is not None:
            try:
                for packet in self._stream.encode():
                    self._container.mux(packet)
            finally:
                self._container.close()

    def commit(self) -> None:
        """Finish the files and move them to their names."""
        self._close()
        for path in (self.jsonl, self.video):
            if path is not None and self._tmp(path).exists():
                self._tmp(path).replace(path)

    def discard(self) -> None:
        """Close and delete whatever was started."""
        with contextlib.suppress(Exception):  # a broken half-file is deleted anyway
            self._close()
        for path in (self.jsonl, self.video):
            if path is not None:
                self._tmp(path).unlink(missing_ok=True)


_COLOURS = {"tracking": (40, 220, 40), "acquiring": (240, 200, 30), "redetecting": (240, 140, 30)}


def _annotate(image: np.ndarray, state: Any) -> np.ndarray:
    """A copy of an HxWx3 uint8 RGB frame with the box, the state and the score drawn on it."""
    import cv2

    out = image.copy()
    colour = _COLOURS.get(state.state.value, (230, 40, 40))
    if state.box is not None:
        b = state.box
        cv2.rectangle(out, (round(b.x0), round(b.y0)), (round(b.x1) - 1, round(b.y1) - 1), colour, 2)
    score = "" if state.score is None else f" {state.score:.2f}"
    cv2.putText(
        out,
        f"{state.frame} {state.state.value}{score}",
        (8, 22),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.6,
        colour,
        2,
        cv2.LINE_AA,
    )
    return out
