"""The GCS's own log lines (the `server.*` loggers: losses, re-detections, link changes): one format for
every place that writes them (`tar-gcs serve` on stderr, `tar-gcs eval` into gcs.log)."""

from __future__ import annotations

import logging

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_handler(handler: logging.Handler, datefmt: str | None = None) -> logging.Logger:
    """Attach `handler`, formatted as FORMAT, to the `server` logger; returns that logger."""
    handler.setFormatter(logging.Formatter(FORMAT, datefmt))
    log = logging.getLogger("server")
    log.addHandler(handler)
    return log
