"""`tar-gcs eval --scenario NAME [--modality box|template|click] [--perception pipeline|oracle]
[--duration S] [--out DIR] [--config PATH]` and `tar-gcs eval --suite paper [--duration S] [--out DIR]
[--results PATH]`.

One run: starts tar-sim and the mission engine (real RTSP, real MAVSDK, truth over UDP), takes off, gives
the query, engages, follows for --duration seconds, lands, and writes DIR/summary.json, trajectory.png,
dtw.png, the run folder (DIR/runs/<id>/), sim.log and gcs.log (see server.evaluation.suite and .report).
The suite runs the paper's cases into DIR/<case>/, prints a markdown table beside the paper's real-flight
numbers and writes it to --results (default docs/results.md).

Exit codes: 0 done (a run that misses the goals still exits 0: the numbers are the result), 1 a run
failed (simulator, flight step, tracking never acquired; the vehicle is landed first), 2 bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

MODALITIES = ("box", "template", "click")


def register(parser: argparse.ArgumentParser) -> None:
    """Add the eval command's arguments."""
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenario", metavar="NAME", help="scenario name (configs/scenarios) or YAML path")
    what.add_argument("--suite", choices=["paper"], help="run the paper's cases")
    parser.add_argument("--modality", choices=MODALITIES, default="box", help="query kind (default box)")
    parser.add_argument("--perception", choices=["pipeline", "oracle"], default="pipeline",
                        help="pipeline: the models track; oracle: the servo gets the truth box")  # fmt: skip
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of following (default 30; suite 40)")  # fmt: skip
    parser.add_argument("--out", metavar="DIR", default=None, help="output folder (default eval/<time>)")
    parser.add_argument("--results", metavar="PATH", default="docs/results.md", help="suite: markdown out")
    parser.add_argument("--config", metavar="PATH", help="GCS settings YAML (connection is set by eval)")


def _check(args: argparse.Namespace) -> str | None:
    from server.evaluation.suite import read_scenario

    if args.duration is not None and not 1.0 <= args.duration <= 3600.0:
        return f"--duration {args.duration:g} must lie within 1..3600 s"
    if args.scenario:
        try:
            if not read_scenario(args.scenario):
                return f"scenario {args.scenario!r} is empty"
        except ValueError as exc:
            return str(exc).splitlines()[0]
    if args.config and not Path(args.config).is_file():
        return f"settings file {args.config} does not exist"
    return None


def run(args: argparse.Namespace) -> int:
    """Run the command. Returns the exit code (0 ok, 1 a run failed, 2 bad input)."""
    err = _check(args)
    if err:
        print(f"tar-gcs eval: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or f"eval/{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        return asyncio.run(_suite(args, out) if args.suite else _one(args, out))
    except KeyboardInterrupt:
        print("tar-gcs eval: interrupted (vehicle landed, simulator stopped)", file=sys.stderr)
        return 1


async def _one(args: argparse.Namespace, out: Path) -> int:
    from server.evaluation.suite import case_for, run_case

    name, _ = case_for(args.scenario, args.modality, args.perception)
    try:
        summary = await run_case(args.scenario, args.modality, args.perception, args.duration or 30.0, out,
                                 config=args.config, progress=_say, name=name)  # fmt: skip
    except Exception as exc:  # each step's error is one line; the vehicle was landed before this
        print(f"tar-gcs eval: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2))
    print(f"wrote {out / 'summary.json'}, {out / 'trajectory.png'}, {out / 'dtw.png'}")
    return 0


async def _suite(args: argparse.Namespace, out: Path) -> int:
    from server.evaluation.suite import paper_suite, results_markdown, results_table, run_case

    duration, t0, rows, failed = args.duration or 40.0, time.monotonic(), [], 0
    for case in paper_suite():
        _say(f"=== {case.name} ({case.scenario}, {case.modality}, {case.perception})")
        try:
            s = await run_case(case.scenario, case.modality, case.perception, duration, out / case.name,
                               config=args.config, progress=_say, name=case.name)  # fmt: skip
            rows.append((case, s, None))
        except Exception as exc:
            failed += 1
            rows.append((case, None, _one_line(exc)))
            _say(f"{case.name} failed: {_one_line(exc)}")
    table = results_table(rows)
    print(table)
    path = Path(args.results)
    text = results_markdown(table, duration, time.monotonic() - t0)
    await asyncio.to_thread(_write, path, text)
    print(f"wrote {path}")
    return 1 if failed else 0


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _say(line: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {line}", flush=True)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
