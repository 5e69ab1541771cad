"""`tar-gcs serve`: the GCS web server (FastAPI + uvicorn), the mission engine and the viser view.

Start-up order: settings, then the listening sockets (the HTTP port is bound here and handed to uvicorn;
the MAVLink and truth UDP ports are tried), and only then the app and its mission. A busy port or a bad
setting is one line on stderr and exit 2 before anything else starts: uvicorn binds after the app's
start-up, and its exit on a bind error would skip the mission's shutdown (MAVSDK's threads then abort the
interpreter's exit with `terminate called without an active exception`).
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
from urllib.parse import urlsplit


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="settings YAML (default: configs/default.yaml values)")
    parser.add_argument("--host", help="bind address (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=int, help="HTTP port (default 8000)")
    parser.add_argument("--viser-port", type=int, help="port of the viser 3D view (default 8081)")


class StartupError(Exception):
    """The server cannot start (a busy port, an address that does not exist). One line."""


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app, operator_token
    from server.settings import load_settings

    overrides = {
        k: v for k, v in (("host", args.host), ("port", args.port), ("viser_port", args.viser_port)) if v
    }
    try:
        settings = load_settings(args.config, **({"server": overrides} if overrides else {}))
        http = bind_tcp(settings.server.host, settings.server.port, "HTTP")
        try_udp_urls(settings.connection.mavlink_url, settings.connection.truth_url)
    except (ValueError, StartupError) as exc:
        print(f"tar-gcs serve: {exc}", file=sys.stderr)
        return 2
    _log_events()
    token = operator_token(settings)
    app = create_app(settings, token=token)
    host = settings.server.host
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    # the token in the fragment: the browser never sends it to the server (no access log, no Referer)
    print(f"TAR GCS: open http://{shown}:{settings.server.port}/#token={token}", flush=True)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {host}: anyone who can reach it and has the token can fly", flush=True)
    # No permessage-deflate: zlib over every JPEG of /ws/video (already compressed) cost the server ~8 % of a
    # core per video client and held /api/status at ~300 ms with 8 of them (docs/benchmarks.md).
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws_per_message_deflate=False))
    server.run(sockets=[http])
    if not server.started:
        print("tar-gcs serve: start-up failed (the reason is above)", file=sys.stderr)
        return 2
    return 0


def bind_tcp(host: str, port: int, what: str) -> socket.socket:
    """A listening TCP socket on host:port (IPv4 or IPv6). Raises StartupError (one line) when it cannot."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        family, kind, proto, _, addr = infos[0]
        sock = socket.socket(family, kind, proto)
    except OSError as exc:
        raise StartupError(f"{what} address {host}:{port}: {exc.strerror or exc}") from None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart within TIME_WAIT
        sock.bind(addr)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise StartupError(f"{what} port {host}:{port} is not free: {exc.strerror or exc}") from None
    sock.set_inheritable(True)
    return sock


def try_udp_urls(*urls: str | None) -> None:
    """Raise StartupError when a listening UDP URL's port (udpin://, udp://) is taken by another process.

    The port is bound and released at once: the mission binds it a moment later (MAVSDK, TruthReceiver).
    """
    for url in urls:
        if not url:
            continue
        parts = urlsplit(url)
        if parts.scheme not in ("udpin", "udp") or parts.port is None:
            continue
        host = parts.hostname or "0.0.0.0"
        try:
            family = socket.getaddrinfo(host, parts.port, type=socket.SOCK_DGRAM)[0][0]
            with socket.socket(family, socket.SOCK_DGRAM) as sock:
                sock.bind((host, parts.port))
        except OSError as exc:
            why = exc.strerror or exc
            raise StartupError(f"UDP port {host}:{parts.port} ({url}) is not free: {why}") from None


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
