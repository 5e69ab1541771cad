"""`tar-gcs bench [NAME ...]`: run the benchmark scripts under benchmarks/ (each prints a markdown table)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"


def available() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"which to run (default all): {available()}")


def run(args: argparse.Namespace) -> int:
    names = args.names or available()
    unknown = [n for n in names if n not in available()]
    if unknown:
        print(f"tar-gcs bench: unknown benchmark(s) {unknown}; known: {available()}", file=sys.stderr)
        return 2
    failed = []
    for name in names:
        print(f"\n## {name}\n", flush=True)
        rc = subprocess.call([sys.executable, str(BENCH_DIR / f"bench_{name}.py")], cwd=BENCH_DIR.parent)
        if rc != 0:
            failed.append(name)
    if failed:
        print(f"tar-gcs bench: failed: {failed}", file=sys.stderr)
        return 1
    return 0
