"""Real-footage tracking benchmark (issue 11): trackers side by side on real videos and photo pairs.

Data: OpenCV's sample videos and photographs from Debian's opencv-doc (`make bench-data` copies them into
the user cache dir); truth in benchmarks/data/real_truth.json, made without any tracker
(benchmarks/make_real_truth.py says how), split into dev and heldout before any result was seen; the
two splits are reported separately.

Trackers (one interface, benchmarks/real_trackers.py): csrt, kcf, mil (plain OpenCV at full resolution,
every frame, offline: their answers do not depend on timing), ours (the working tree's TrackSession with
the real models, box query, --redetect auto) and ours-before (the same adapter on a `git worktree` of
BEFORE_REV, the last commit before issue 11's work, in a subprocess with that checkout first on
PYTHONPATH), all in the same run. `--ours-rev REV` runs ours from a checkout of REV instead. How ours is
fed: --pace realtime (default: frames at the source's rate like a live camera, none dropped, nothing
awaited; what an operator meets, and the only pace at which a search has the time a live one has) or fast
(as `tar-gcs track --fast`: the first acquisition awaited, then every frame as fast as possible with the
models beside it: other load matters little, but an occluded target's re-detection has 1-2 s of wall
time where a camera gives it 3).

Per sequence and per split: OTB success AUC and precision at 20 px (%), VOT-LT F with its Pr/Re (from
the per-frame confidence), re-detection time after each absence, false adoptions (episodes and frames),
median ms per update (ours: the fast path's own time); server/evaluation/longterm.py defines them. Frame 0
is the init frame (the truth box is given) and is not scored. Template pairs: `tar-gcs detect SCENE
--template PHOTO --json` for ours and ours-before; found = IoU >= 0.5 with the truth, an absent object is
answered right by no box.

Usage: python benchmarks/bench_real.py [--trackers csrt,kcf,mil,ours,ours-before] [--sequences a,b]
    [--max-frames N] [--pace fast|realtime] [--no-pairs] [--json OUT] [--sheets DIR] [--ours-rev REV]
    [--before-rev REV]
--max-frames (default 300) caps each sequence to keep a run to minutes on 2 cores; --sheets DIR only
writes the truth's contact sheets.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(ROOT / "benchmarks"))

from real_footage import DataError, check_files, data_dir, load_truth, sequences, write_sheets  # noqa: E402
from real_trackers import OPENCV_KINDS, PACES, make, run_sequence  # noqa: E402

from server.evaluation.longterm import SequenceRecord, Summary, box_iou, summarise  # noqa: E402

BEFORE_REV = "8b80a8b"  # the last commit before issue 11's work
DEFAULT_TRACKERS = "ours,ours-before,csrt,kcf,mil"  # ours first: the tree may change during a run
DEFAULT_MAX_FRAMES = 300
FOUND_IOU = 0.5  # a template answer overlapping the truth this much found the object


def _git(*args: str, where: Path = ROOT) -> str:
    return subprocess.run(["git", "-C", str(where), *args], check=True, capture_output=True, text=True).stdout


def code_state(where: Path = ROOT) -> str:
    """The checkout's short commit, '+ uncommitted changes' when tracked files differ from it."""
    commit = _git("rev-parse", "--short", "HEAD", where=where).strip()
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no", where=where).strip())
    return f"{commit}{' + uncommitted changes' if dirty else ''}"


def checkout(rev: str) -> Path:
    """A `git worktree` of rev under the data dir (made once, reused)."""
    try:
        sha = _git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}").strip()
    except subprocess.CalledProcessError:
        raise RuntimeError(f"{rev!r} is not a commit of this repository") from None
    path = data_dir() / "checkouts" / sha[:12]
    if not (path / "server").is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        _git("worktree", "add", "--detach", str(path), sha)
    return path


def run_worker(tracker: str, code: Path, names: list[str], args: argparse.Namespace) -> dict:
    """The tracker in benchmarks/real_worker.py with `code` first on PYTHONPATH; its JSON result."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, str(ROOT / "benchmarks" / "real_worker.py"), "--tracker", tracker]
        cmd += ["--sequences", ",".join(names), "--max-frames", str(args.max_frames), "--out", str(out)]
        cmd += ["--pace", args.pace] + (["--pairs"] if not args.no_pairs else [])
        env = {**os.environ, "PYTHONPATH": str(code)}
        rc = subprocess.call(cmd, env=env, cwd=str(code))
        if rc != 0 or not out.is_file():
            raise RuntimeError(f"{tracker} worker failed (exit {rc}) with {code} on PYTHONPATH")
        return json.loads(out.read_text())


def run_local(tracker: str, seqs: list, root: Path, max_frames: int) -> dict:
    t = make(tracker)
    try:
        runs = {s.name: run_sequence(t, s.frames(root, max_frames), s.truth[0], s.fps) for s in seqs}
    finally:
        t.close()
    return {"server": None, "sequences": runs, "pairs": []}


def record(seq, run: dict) -> SequenceRecord:
    """The scored frames (1..n-1: frame 0 is the init frame) of one tracker's run on seq."""
    n = len(run["boxes"])
    return SequenceRecord.from_frames(seq.truth[1:n], run["boxes"][1:], run["confidence"][1:], seq.fps)


def _redetect(s: Summary) -> str:
    if not s.redetect_s:
        return "-"
    return ", ".join("never" if v is None else f"{v:.2f} s" for v in s.redetect_s)


def _cells(s: Summary, ms: list[float]) -> list[str]:
    lt = s.lt
    return [
        f"{100 * s.auc:.1f}",
        f"{100 * s.precision_20:.1f}",
        f"{lt.f:.2f} ({lt.precision:.2f}/{lt.recall:.2f})",
        _redetect(s),
        f"{s.adoptions.episodes} ({s.adoptions.frames} fr)",
        f"{np.median(ms):.1f}" if ms else "-",
    ]


HEAD = "| AUC % | P@20 % | F (Pr/Re) | re-detect | false adoptions | ms/frame |"


def sequence_table(seqs: list, results: dict) -> list[str]:
    lines = [f"| sequence | split | frames | tracker {HEAD}", "|---|---|---:|---" + "|---:" * 6 + "|"]
    for seq in seqs:
        for name, res in results.items():
            run = res["sequences"][seq.name]
            row = [seq.name, seq.split, str(len(run["boxes"]) - 1), name]
            lines.append("| " + " | ".join(row + _cells(summarise([record(seq, run)]), run["ms"])) + " |")
    return lines


def split_table(seqs: list, results: dict) -> tuple[list[str], dict]:
    lines = [f"| split | tracker | sequences {HEAD}", "|---|---|---:" + "|---:" * 6 + "|"]
    overall: dict = {}
    for split in ("dev", "heldout"):
        part = [s for s in seqs if s.split == split]
        if not part:
            continue
        for name, res in results.items():
            recs = [record(s, res["sequences"][s.name]) for s in part]
            ms = [m for s in part for m in res["sequences"][s.name]["ms"]]
            summary = summarise(recs)
            overall.setdefault(split, {})[name] = _summary_json(summary, ms)
            found = [v for v in summary.redetect_s if v is not None]
            redet = f"median {np.median(found):.2f} s, " if found else ""
            cells = _cells(summary, ms)
            cells[3] = f"{redet}{len(found)}/{len(summary.redetect_s)} found" if summary.redetect_s else "-"
            lines.append("| " + " | ".join([split, name, str(len(part)), *cells]) + " |")
    return lines, overall


def _summary_json(s: Summary, ms: list[float]) -> dict:
    return {
        "auc": s.auc,
        "precision_20": s.precision_20,
        "f": s.lt.f,
        "pr": s.lt.precision,
        "re": s.lt.recall,
        "tau": s.lt.threshold,
        "redetect_s": s.redetect_s,
        "false_adoptions": s.adoptions.episodes,
        "false_frames": s.adoptions.frames,
        "ms_median": float(np.median(ms)) if ms else None,
    }


def pair_table(truth: dict, results: dict) -> list[str]:
    lines = [
        "| pair | split | truth | code | answer | score | IoU | right |",
        "|---|---|---|---|---|---:|---:|---|",
    ]
    tally: dict = {}
    for name, res in results.items():
        for pair, got in zip(truth["pairs"], res["pairs"], strict=True):
            want, box = pair["truth"], got["box"]
            if want is None:
                right, ov = box is None, "-"
            else:
                iou = 0.0 if box is None else float(box_iou(np.array([box]), np.array([want]))[0])
                right, ov = iou >= FOUND_IOU, f"{iou:.2f}"
            answer = "no box" if box is None else "[" + ", ".join(f"{v:.0f}" for v in box) + "]"
            score = "-" if got["score"] is None else f"{got['score']:.2f}"
            kind = "absent" if want is None else "present"
            row = [pair["name"], pair["split"], kind, name, answer, score, ov, "yes" if right else "no"]
            lines.append("| " + " | ".join(row) + " |")
            key = (pair["split"], name, kind)
            tally[key] = [tally.get(key, [0, 0])[0] + right, tally.get(key, [0, 0])[1] + 1]
    lines += ["", "| split | code | present found | absent answered 'no box' |", "|---|---|---:|---:|"]
    for split in ("dev", "heldout"):
        for name in results:
            p, a = tally.get((split, name, "present"), [0, 0]), tally.get((split, name, "absent"), [0, 0])
            lines.append(f"| {split} | {name} | {p[0]}/{p[1]} | {a[0]}/{a[1]} |")
    return lines


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--trackers", default=DEFAULT_TRACKERS, help=f"comma-separated (default {DEFAULT_TRACKERS})"
    )
    p.add_argument("--sequences", default="", help="comma-separated sequence names (default all)")
    p.add_argument("--max-frames", type=int, default=DEFAULT_MAX_FRAMES, help="frames per sequence at most")
    p.add_argument("--pace", choices=PACES, default="realtime", help="how ours is fed (default realtime)")
    p.add_argument("--no-pairs", action="store_true", help="skip the template pairs")
    p.add_argument("--json", metavar="OUT", help="write every record and score as JSON")
    p.add_argument("--sheets", metavar="DIR", help="only write contact sheets of the truth into DIR")
    p.add_argument(
        "--ours-rev", metavar="REV", help="run ours from a checkout of REV (default: working tree)"
    )
    p.add_argument("--before-rev", metavar="REV", default=BEFORE_REV, help="the code before issue 11")
    args = p.parse_args(argv)
    args.trackers = [t for t in args.trackers.split(",") if t]
    unknown = [t for t in args.trackers if t not in (*OPENCV_KINDS, "ours", "ours-before")]
    if unknown or args.max_frames < 2:
        p.error(f"unknown tracker(s) {unknown}" if unknown else "--max-frames must be >= 2")
    return args


def run_all(args: argparse.Namespace, truth: dict, seqs: list, root: Path) -> dict:
    names = [s.name for s in seqs]
    results: dict = {}
    for name in args.trackers:
        t0 = time.monotonic()
        print(f"running {name} ...", file=sys.stderr, flush=True)
        if name in OPENCV_KINDS:
            results[name] = run_local(name, seqs, root, args.max_frames)
        else:
            rev = args.before_rev if name == "ours-before" else args.ours_rev
            code = ROOT if rev is None else checkout(rev)
            state = code_state(code)  # the code this worker imports, as it is when it starts
            results[name] = {**run_worker(name, code, names, args), "code": state}
            print(f"  {name}: code at {state}", file=sys.stderr, flush=True)
        print(f"  {name}: {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    truth = load_truth()
    try:
        root = check_files(truth)
        seqs = sequences(truth, [n for n in args.sequences.split(",") if n])
    except (DataError, ValueError) as exc:
        print(f"bench_real: error: {exc}", file=sys.stderr)
        return 2
    if args.sheets:
        for p in write_sheets(truth, root, Path(args.sheets)):
            print(p)
        return 0
    state = code_state()
    load = os.getloadavg()[0]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    try:
        results = run_all(args, truth, seqs, root)
    except (RuntimeError, subprocess.CalledProcessError) as exc:  # a worker or git failed
        print(f"bench_real: error: {exc}", file=sys.stderr)
        return 1
    codes = ", ".join(f"{k} at {v['code']}" for k, v in results.items() if "code" in v)
    cap = f"max {args.max_frames} frames per sequence, ours paced {args.pace}"
    print(f"Real footage, {started}, tree at {state} ({codes}), {os.cpu_count()} cores, "
          f"load {load:.1f} at start, {cap}\n")  # fmt: skip
    print("\n".join(sequence_table(seqs, results)) + "\n")
    lines, overall = split_table(seqs, results)
    print("\n".join(lines) + "\n")
    code_results = {k: v for k, v in results.items() if v["pairs"]}
    if code_results:
        print("\n".join(pair_table(truth, code_results)))
    if args.json:
        meta = {
            "date": started,
            "tree": state,
            "pace": args.pace,
            "machine": platform.platform(),
            "load": load,
        }
        Path(args.json).write_text(json.dumps({**meta, "overall": overall, "results": results}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
