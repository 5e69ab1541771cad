"""`tar-gcs eval --scenario NAME [--modality box|template|click] [--perception pipeline|oracle]
[--duration S] [--out DIR] [--config PATH]` and `tar-gcs eval --suite paper|hard [--duration S] [--out DIR]
[--results PATH] [--repeat N]`.

One run: starts tar-sim and the mission engine (real RTSP, real MAVSDK, truth over UDP), takes off, gives
the query, engages, follows for --duration seconds, lands, and writes DIR/summary.json, trajectory.png,
dtw.png, the run folder (DIR/runs/<id>/), sim.log and gcs.log (see server.experiments.suite and .report).
The suite runs the paper's cases into DIR/<case>/, prints a markdown table beside the paper's real-flight
numbers and writes it to --results (default docs/results.md); `--suite hard` runs the hard scenarios
(server.experiments.hard) into docs/results-hard.md by default; --repeat N runs each case N times into
DIR/<case>/runN/ and reports its median run (runs on a loaded 2-core machine vary a lot).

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

from server.commands.output import say
from server.pipeline.errors import one_line

MODALITIES = ("box", "template", "click")


def register(parser: argparse.ArgumentParser) -> None:
    """Add the eval command's arguments."""
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenario", metavar="NAME", help="scenario name (configs/scenarios) or YAML path")
    what.add_argument("--suite", choices=["paper", "hard"], help="run the paper's cases or the hard ones")
    parser.add_argument("--modality", choices=MODALITIES, default="box", help="query kind (default box)")
    parser.add_argument("--perception", choices=["pipeline", "oracle"], default="pipeline",
                        help="pipeline: the models track; oracle: the servo gets the truth box")  # fmt: skip
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of following (default 30; suite 40)")  # fmt: skip
    parser.add_argument("--out", metavar="DIR", default=None, help="output folder (default eval/<time>)")
    parser.add_argument("--results", metavar="PATH", default=None,
                        help="suite: markdown out (docs/results.md; hard: docs/results-hard.md)")  # fmt: skip
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="suite: run each case N times, report the median run (default 1)")  # fmt: skip
    parser.add_argument("--config", metavar="PATH", help="GCS settings YAML (connection is set by eval)")
    parser.add_argument("--camera", choices=["sensor", "clean"], default="sensor",
                        help="tar-sim's camera: sensor effects (default) or the clean render")  # fmt: skip


def _check(args: argparse.Namespace) -> str | None:
    from server.experiments.suite import scenario_file

    if not 1 <= args.repeat <= 9:
        return f"--repeat {args.repeat} must lie within 1..9"
    if args.repeat > 1 and not args.suite:
        return "--repeat is for --suite (a single run is one run)"
    if args.duration is not None and not 1.0 <= args.duration <= 3600.0:
        return f"--duration {args.duration:g} must lie within 1..3600 s"
    if args.scenario:
        try:
            scenario_file(args.scenario)
        except ValueError as exc:
            return str(exc).splitlines()[0]
    if args.config and not Path(args.config).is_file():
        return f"settings file {args.config} does not exist"
    if args.config:  # before the simulator starts: a bad value is bad input, not a failed run
        from server.settings import load_settings

        try:
            load_settings(args.config)
        except ValueError as exc:
            return one_line(exc)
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
    from server.experiments.suite import case_for, run_case

    name, _ = case_for(args.scenario, args.modality, args.perception)
    try:
        summary = await run_case(args.scenario, args.modality, args.perception, args.duration or 30.0, out,
                                 config=args.config, progress=say, name=name, camera=args.camera)  # fmt: skip
    except Exception as exc:  # each step's error is one line; the vehicle was landed before this
        print(f"tar-gcs eval: error: {one_line(exc)}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2))
    print(f"wrote {out / 'summary.json'}, {out / 'trajectory.png'}, {out / 'dtw.png'}")
    return 0


async def _suite(args: argparse.Namespace, out: Path) -> int:
    from server.experiments import hard
    from server.experiments.suite import median_run, paper_suite, results_markdown, results_table, run_case

    duration, t0, rows, failed = args.duration or 40.0, time.monotonic(), [], 0
    for case in hard.hard_suite() if args.suite == "hard" else paper_suite():
        runs: list[tuple[dict | None, str | None]] = []
        for k in range(args.repeat):
            rep = f", run {k + 1} of {args.repeat}" if args.repeat > 1 else ""
            say(f"=== {case.name} ({case.scenario}, {case.modality}, {case.perception}{rep})")
            folder = out / case.name / f"run{k + 1}" if args.repeat > 1 else out / case.name
            try:
                s = await run_case(case.scenario, case.modality, case.perception, duration, folder,
                                   config=args.config, progress=say, name=case.name,
                                   camera=args.camera)  # fmt: skip
                runs.append((s, None))
            except Exception as exc:
                failed += 1
                runs.append((None, one_line(exc)))
                say(f"{case.name} failed: {one_line(exc)}")
        rows.append((case, *median_run(runs)))
    table = hard.hard_table(rows) if args.suite == "hard" else results_table(rows)
    print(table)
    path = Path(args.results or ("docs/results-hard.md" if args.suite == "hard" else "docs/results.md"))
    write_md = hard.hard_markdown if args.suite == "hard" else results_markdown
    text = write_md(table, duration, time.monotonic() - t0, args.repeat, args.camera)
    await asyncio.to_thread(_write, path, text)
    print(f"wrote {path}")
    return 1 if failed else 0


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
