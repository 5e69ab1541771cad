"""Guards on what a client may send: body size caps (413 before the body is parsed)."""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

JSON_LIMIT_BYTES = 64 * 1024
UPLOAD_LIMIT_BYTES = 10 * 1024 * 1024 + 64 * 1024  # the 10 MB template plus multipart framing
UPLOAD_PATHS = ("/api/target/template",)


class BodyLimitMiddleware:
    """Refuse request bodies over the cap with 413 before they are parsed (pure ASGI).

    A declared Content-Length over the cap is refused at once; a body without one (chunked) is read up to
    the cap first and replayed to the app, or refused when it passes the cap.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = UPLOAD_LIMIT_BYTES if scope["path"] in UPLOAD_PATHS else JSON_LIMIT_BYTES
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None:
            if not declared.isdigit() or int(declared) > limit:
                await _too_large(send, limit)
                return
            await self.app(scope, receive, send)  # the HTTP server enforces the declared length
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                return  # the client went away
            size += len(msg.get("body", b""))
            if size > limit:
                await _too_large(send, limit)
                return
            chunks.append(msg.get("body", b""))
            if not msg.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _too_large(send: Send, limit: int) -> None:
    body = f'{{"detail":"request body larger than {limit} bytes"}}'.encode()
    await send(
        {"type": "http.response.start", "status": 413, "headers": [(b"content-type", b"application/json")]}
    )
    await send({"type": "http.response.body", "body": body})
