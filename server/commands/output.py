"""What the subcommands print: timestamped progress lines and one-line errors."""

from __future__ import annotations

import time


def say(line: str) -> None:
    """Print a progress line, stamped with the local wall-clock time (HH:MM:SS), flushed at once."""
    print(f"[{time.strftime('%H:%M:%S')}] {line}", flush=True)


def one_line(exc: BaseException | str) -> str:
    """An exception (or message) as one line for a CLI error: line breaks folded; else the type's name."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
