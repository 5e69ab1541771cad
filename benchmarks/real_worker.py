"""One tracker of the real-footage benchmark in its own process, so that `server` can come from another
checkout: `PYTHONPATH=CHECKOUT python benchmarks/real_worker.py --tracker ours --out FILE ...`.

Writes {"server": the imported package's path, "sequences": {name: run_sequence's record}, "pairs":
[{"name", "box", "score", "s"}]} as JSON. Template pairs go through `tar-gcs detect SCENE --template
PHOTO --json` (server.cli.main in this process; each call loads the models, as the command does).
Imports nothing from `server` that the older checkout lacks.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
from real_footage import check_files, load_truth, pair_images, sequences
from real_trackers import make, run_sequence


def detect_pairs(pairs: list[dict], root: Path) -> list[dict]:
    """Each template pair through `tar-gcs detect SCENE --template PHOTO --json`."""
    from server.cli import main

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for pair in pairs:
            template, scene = pair_images(pair, root)
            tpl, scn = Path(tmp) / f"{pair['name']}_template.png", Path(tmp) / f"{pair['name']}_scene.png"
            cv2.imwrite(str(tpl), cv2.cvtColor(template, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(scn), cv2.cvtColor(scene, cv2.COLOR_RGB2BGR))
            buf = io.StringIO()
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(buf):
                rc = main(["detect", str(scn), "--template", str(tpl), "--json"])
            lines = buf.getvalue().strip().splitlines()
            result = json.loads(lines[-1]) if rc == 0 and lines else {"box": None, "score": None}
            entry = {"name": pair["name"], "box": result.get("box"), "score": result.get("score")}
            out.append({**entry, "s": time.perf_counter() - t0, "rc": rc})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description="one tracker of bench_real.py in its own process")
    parser.add_argument("--tracker", required=True)
    parser.add_argument("--sequences", default="", help="comma-separated names (default all)")
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--pace", default="fast", help="ours: fast or realtime (real_trackers.py)")
    parser.add_argument("--pairs", action="store_true", help="also run the template pairs")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    import server

    truth = load_truth()
    root = check_files(truth)
    names = [n for n in args.sequences.split(",") if n]
    result: dict = {"server": str(Path(server.__file__).parent), "sequences": {}, "pairs": []}
    tracker = make(args.tracker, args.pace)
    try:
        for seq in sequences(truth, names):
            print(f"  {args.tracker}: {seq.name}", file=sys.stderr, flush=True)
            frames = seq.frames(root, args.max_frames)
            result["sequences"][seq.name] = run_sequence(tracker, frames, seq.truth[0], seq.fps)
    finally:
        tracker.close()
    if args.pairs:
        result["pairs"] = detect_pairs(truth["pairs"], root)
    Path(args.out).write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
