"""What the subcommands print: timestamped progress lines and one-line errors."""

from __future__ import annotations

import time


def say(line: str) -> None:
    """Print a progress line, stamped with the local wall-clock time (HH:MM:SS), flushed at once."""
    print(f"[{time.strftime('%H:%M:%S')}] {line}", flush=True)
