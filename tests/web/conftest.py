"""Browser-test harness: the GCS app served by uvicorn in a thread, Debian's Chromium driven by Playwright.

Chromium is the system one (`/usr/bin/chromium`, apt package `chromium`), never a Playwright download.
Screenshots go to `artifacts/web/` in the repository root.
"""

from __future__ import annotations

import re
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from server.app import create_app
from server.settings import Settings
from server.viz import Scene3D
from tests.web.scripted_mission import ScriptedMission

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "web"
TOKEN = "browser-test-token"
VIEWPORT = {"width": 1400, "height": 860}


class ServerThread:
    """A uvicorn server for an ASGI app in a background thread, on a free 127.0.0.1 port."""

    def __init__(self, app: Any) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 20.0) -> None:
        """Start serving; raise when the app's lifespan does not come up in time."""
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"uvicorn did not start on {self.url} within {timeout_s} s")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.sock.close()


@dataclass
class Gcs:
    """A served GCS app with its scripted mission."""

    url: str
    token: str
    app: Any
    mission: ScriptedMission = field(init=False)

    def __post_init__(self) -> None:
        self.mission = self.app.state.mission

    @property
    def page_url(self) -> str:
        return f"{self.url}/#token={self.token}"  # as `tar-gcs serve` prints it: never sent to the server


def serve_scripted(**mission_kwargs: Any) -> tuple[ServerThread, Gcs]:
    """Serve create_app(...) with a ScriptedMission(**mission_kwargs) on a free port."""
    app = create_app(Settings(), mission_factory=lambda s: ScriptedMission(s, **mission_kwargs), token=TOKEN)
    server = ServerThread(app)
    server.start()
    return server, Gcs(server.url, TOKEN, app)


@pytest.fixture(scope="module")
def gcs_with_viser() -> Iterator[Gcs]:
    """A GCS that relays a real viser scene (server.viz.Scene3D on a free loopback port) at /view3d."""
    scene = Scene3D(port=0)
    server, g = serve_scripted(view3d_upstream=scene.url)
    scene.update([0.0, 0.0, -5.0], 30.0, [3.0, 1.0, 0.0])
    yield g
    server.stop()
    scene.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """Debian's Chromium, headless, launched once per session (fails clearly when it is not installed)."""
    if shutil.which(CHROMIUM) is None:
        pytest.fail(f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    # Playwright's launch() already gives Chromium a fresh temporary profile (it refuses --user-data-dir).
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def gcs() -> Iterator[Gcs]:
    """The GCS app on a free port with a ScriptedMission (real JPEG frames at 30 fps)."""
    server, g = serve_scripted()
    yield g
    server.stop()


@dataclass
class PageErrors:
    """Uncaught exceptions and console errors seen on a page; a test may allow the ones it provokes."""

    items: list[str] = field(default_factory=list)
    allowed: list[str] = field(default_factory=list)

    def allow(self, *patterns: str) -> None:
        """Accept console errors matching these regexes (e.g. the browser's log of an expected 409)."""
        self.allowed.extend(patterns)

    def unexpected(self) -> list[str]:
        return [e for e in self.items if not any(re.search(p, e) for p in self.allowed)]


@pytest.fixture
def page_errors() -> PageErrors:
    return PageErrors()


@pytest.fixture
def open_page(browser: Any, page_errors: PageErrors) -> Iterator[Callable[..., Any]]:
    """Open the operator page of a Gcs in a fresh context; on teardown, fail on any JS error seen."""
    contexts: list[Any] = []

    def _open(g: Gcs, viewport: dict[str, int] | None = None, with_token: bool = True) -> Any:
        ctx = browser.new_context(viewport=viewport or VIEWPORT)
        contexts.append(ctx)
        page = ctx.new_page()
        page.on("pageerror", lambda exc: page_errors.items.append(f"pageerror: {exc}"))
        page.on(
            "console",
            lambda msg: (
                page_errors.items.append(f"console.{msg.type}: {msg.text}") if msg.type == "error" else None
            ),
        )
        page.goto(g.page_url if with_token else g.url)
        return page

    yield _open
    for ctx in contexts:
        ctx.close()
    bad = page_errors.unexpected()
    assert bad == [], f"JS errors on the page: {bad}"


def screenshot(page: Any, name: str) -> Path:
    """Save a PNG of the page under artifacts/web/ and return its path."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path))
    return path
