"""The GCS's own log lines (the `server.*` loggers: losses, re-detections, link changes): one format for
every place that writes them (`tar-gcs serve` on stderr, `tar-gcs eval` into gcs.log)."""

from __future__ import annotations

import logging
import os

ENV_LEVEL = "TAR_GCS_LOG_LEVEL"

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_handler(handler: logging.Handler, datefmt: str | None = None) -> logging.Logger:
    """Attach `handler`, formatted as FORMAT, to the `server` logger; returns that logger."""
    handler.setFormatter(logging.Formatter(FORMAT, datefmt))
    log = logging.getLogger("server")
    log.addHandler(handler)
    return log


def level_from_env(default: int = logging.INFO) -> tuple[int, str | None]:
    """The level $TAR_GCS_LOG_LEVEL names (DEBUG adds every check and search pass), else `default`.

    Returns:
        (level, warning): warning is a line to log when the variable holds no level name, else None.
    """
    wanted = os.environ.get(ENV_LEVEL, "").strip().upper()
    if not wanted:
        return default, None
    level = logging.getLevelName(wanted)
    if isinstance(level, int):
        return level, None
    name = logging.getLevelName(default)
    return default, f"{ENV_LEVEL}={wanted} is not DEBUG, INFO, WARNING or ERROR: using {name}"
