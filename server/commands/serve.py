"""`tar-gcs serve`: the GCS web server (FastAPI + uvicorn), the mission engine and the viser view."""

from __future__ import annotations

import argparse
import logging
import sys


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="settings YAML (default: configs/default.yaml values)")
    parser.add_argument("--host", help="bind address (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, help="HTTP port (default 8000)")
    parser.add_argument("--viser-port", type=int, help="port of the viser 3D view (default 8081)")


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app, operator_token
    from server.settings import load_settings

    overrides = {
        k: v for k, v in (("host", args.host), ("port", args.port), ("viser_port", args.viser_port)) if v
    }
    try:
        settings = load_settings(args.config, **({"server": overrides} if overrides else {}))
    except ValueError as exc:
        print(f"tar-gcs serve: {exc}", file=sys.stderr)
        return 2
    _log_events()
    token = operator_token(settings)
    app = create_app(settings, token=token)
    host = settings.server.host
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    print(f"TAR GCS: open http://{shown}:{settings.server.port}/?token={token}", flush=True)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {host}: anyone who can reach it and has the token can fly", flush=True)
    uvicorn.run(app, host=host, port=settings.server.port, log_level="warning")
    return 0


def _log_events() -> None:
    """The GCS's own log lines (track lost, re-detected, link changes...) on stderr, INFO unless
    $TAR_GCS_LOG_LEVEL says otherwise (DEBUG adds every memory check)."""
    from server.eventlog import add_handler, level_from_env

    log = add_handler(logging.StreamHandler(sys.stderr), "%H:%M:%S")
    level, warning = level_from_env()
    log.setLevel(level)
    log.propagate = False
    if warning:
        log.warning("%s", warning)
