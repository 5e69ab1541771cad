"""`tar-gcs`: the GCS's command line. Subcommands live in server/commands/, imported only when used.

Exit codes: 0 ok, 1 failure while running, 2 bad input (one clear line on stderr).
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS: dict[str, str] = {
    "serve": "run the GCS web server (video, target, flight, settings, runs)",
    "track": "track an object through a video file or stream",
    "detect": "find an object in one image",
    "fly": "headless follow: take off, engage, follow, land",
    "eval": "run scenarios against the simulator and score them by DTW",
    "models": "install, list or verify the model files",
    "bench": "run the benchmarks",
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tar-gcs", description="TAR ground control station")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, help_text in COMMANDS.items():
        if name == wanted:
            module = importlib.import_module(f"server.commands.{name.replace('-', '_')}")
            module.register(sub.add_parser(name, help=help_text, description=help_text))
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(f"server.commands.{args.command}")
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
