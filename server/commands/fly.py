"""`tar-gcs fly SOURCE --mavlink URL (--box X0,Y0,X1,Y1 | --click X,Y | --template IMAGE)
[--takeoff-alt M] [--duration S] [--record DIR] [--truth udp://HOST:PORT] [--config PATH]`.

Headless follow: connect (video SOURCE, vehicle on URL), arm, take off, give the query on the first frame
after takeoff (box and click are pixels of that frame, checked against the frame size before arming),
wait for tracking, engage, follow for --duration seconds (default 60), STOP (Hold), land, wait for
disarm. Progress lines go to stdout; the run is recorded in --record (default settings.server.runs_dir).

Exit codes: 0 landed after the follow; 1 a failure during the flight (tracking never acquired, follow
ended by the watchdog/geofence/link, a refused action), after landing the vehicle safely; 2 bad input (one
line on stderr, nothing flown): bad numbers, unreadable template, bad URL or settings, missing models, a
query outside the frame, no video or vehicle within the connect timeout.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from pathlib import Path
from typing import Any

from server.commands.output import say
from server.pipeline.errors import PipelineError, one_line


class BadInputError(ValueError):
    """Exit 2: the command line or the setup is wrong; nothing was flown."""


def register(parser: argparse.ArgumentParser) -> None:
    """Add the fly command's arguments."""
    parser.add_argument("source", metavar="SOURCE", help="video: rtsp:// URL, file or camera index")
    parser.add_argument(
        "--mavlink", required=True, metavar="URL", help="MAVSDK URL, e.g. udpin://0.0.0.0:14540"
    )
    query = parser.add_mutually_exclusive_group(required=True)
    query.add_argument("--box", metavar="X0,Y0,X1,Y1", help="box around the target, pixels (after takeoff)")
    query.add_argument("--click", metavar="X,Y", help="a point on the target, pixels (after takeoff)")
    query.add_argument("--template", metavar="IMAGE", help="a picture of the target")
    parser.add_argument("--takeoff-alt", type=float, metavar="M", help="takeoff altitude, m")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S", help="seconds of following")
    parser.add_argument("--record", metavar="DIR", help="folder for the run records")
    parser.add_argument("--truth", metavar="udp://HOST:PORT", help="ground-truth / mocap stream to record")
    parser.add_argument("--config", metavar="PATH", help="settings YAML (default: built-in defaults + env)")


def _numbers(text: str, n: int, flag: str) -> list[float]:
    """'1,2' -> [1.0, 2.0]: exactly n finite numbers, else BadInputError."""
    try:
        values = [float(p) for p in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise BadInputError(f"{flag} needs {n} comma-separated numbers, not {text!r}")
    return values


def _query(args: argparse.Namespace) -> Any:
    import cv2
    import numpy as np

    from server.pipeline.types import Box, Click, Template

    if args.box:
        box = Box(*_numbers(args.box, 4, "--box"))
        box.validate(10**6, 10**6)  # empty / inverted boxes now; the frame size once video is up
        return box
    if args.click:
        return Click(*_numbers(args.click, 2, "--click"))
    data = np.fromfile(args.template, dtype=np.uint8) if Path(args.template).is_file() else None
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if bgr is None:
        raise BadInputError(f"cannot read --template {args.template}: not an image file")
    t = Template(np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    t.validate()
    return t


def _settings(args: argparse.Namespace) -> Any:
    from server.settings import load_settings
    from server.truth import parse_udp_url

    if not 1.0 <= args.duration <= 3600.0:
        raise BadInputError(f"--duration {args.duration:g} must lie within 1..3600 s")
    if args.truth:
        parse_udp_url(args.truth)
    if not args.mavlink.startswith(("udpin://", "udpout://", "udp://", "tcpin://", "tcpout://", "serial://")):
        raise BadInputError(
            f"--mavlink {args.mavlink!r} is not a MAVSDK URL (udpin://HOST:PORT, serial://...)"
        )
    conn = {"video_url": args.source, "mavlink_url": args.mavlink, "truth_url": args.truth}
    flight = {} if args.takeoff_alt is None else {"takeoff_alt_m": args.takeoff_alt}
    server = {} if args.record is None else {"runs_dir": args.record}
    try:
        return load_settings(args.config, connection=conn, flight=flight, server=server)
    except ValueError as exc:
        raise BadInputError(" ".join(str(exc).split())[:300]) from None


def run(args: argparse.Namespace) -> int:
    """Run the command. Returns the exit code (0 ok, 1 failure during the flight, 2 bad input)."""
    try:
        query, settings = _query(args), _settings(args)
    except (BadInputError, PipelineError, ValueError, OSError) as exc:
        return _bad(exc)
    try:
        return asyncio.run(_fly(settings, query, args.duration))
    except BadInputError as exc:
        return _bad(exc)
    except KeyboardInterrupt:
        print("tar-gcs fly: interrupted: vehicle landed", file=sys.stderr)
        return 1


async def _fly(settings: Any, query: Any, duration_s: float) -> int:
    from server.experiments import runner
    from server.mission import Mission
    from server.pipeline.types import Box, Click

    mission = Mission(settings, viz=False, runs_dir=Path(settings.server.runs_dir))
    await mission.start()
    try:
        try:
            await runner.wait_ready(
                mission, say, truth=False, timeout_s=settings.connection.connect_timeout_s * 3
            )
            if isinstance(query, Box | Click):
                size = mission.vision.frame_size
                assert size is not None  # wait_ready returns once the first frame has come
                query.validate(*size)
        except (runner.EvalError, PipelineError) as exc:
            raise BadInputError(str(exc)) from None
        try:
            await runner.take_off(mission, say)
            await runner.give_query(mission, query)
            say(f"query given: {type(query).__name__.lower()}; waiting for tracking")
            await runner.wait_for(lambda: runner.is_tracking(mission), 60.0, "the target to be tracked")
            folder = await runner.follow(mission, duration_s, say)
            await runner.land(mission, say)
        except BaseException as exc:
            if not isinstance(exc, Exception):
                await asyncio.shield(runner.land_safely(mission, say))
                raise
            print(f"tar-gcs fly: error: {one_line(exc)}", file=sys.stderr)
            await runner.land_safely(mission, say)
            return 1
    finally:
        await mission.stop()
    say(f"done: run recorded in {folder}")
    return 0


def _bad(exc: BaseException) -> int:
    print(f"tar-gcs fly: error: {one_line(exc)}", file=sys.stderr)
    return 2
