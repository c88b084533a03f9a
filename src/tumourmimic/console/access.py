"""Access to the console: a shared secret for any address other than loopback.

With a token every request (pages, files, the websocket) needs it, as the cookie
:data:`COOKIE` or the query parameter ``token``; a page request without it gets a small
form that asks for it (status 401), anything else a plain 401. The comparison is
constant-time (:func:`hmac.compare_digest`).
"""

from __future__ import annotations

import hmac
import html
from urllib.parse import parse_qs

COOKIE = "tumourmimic_token"
LOOPBACK = ("127.0.0.1", "localhost", "::1")

_FORM = """<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">
<title>tumourmimic console: token</title></head>
<body style="font-family:sans-serif;max-width:30em;margin:4em auto">
<h1>tumourmimic console</h1><p>{message}</p>
<form method="get" action="{path}"><label>Token <input name="token" type="password"
 autofocus></label> <button type="submit">Open</button></form></body></html>"""


def needs_token(host: str) -> bool:
    """True when binding to ``host`` must be protected by a token."""
    return host not in LOOPBACK


class TokenMiddleware:
    """ASGI middleware that refuses requests without the token."""

    def __init__(self, app, token: str) -> None:  # type: ignore[no-untyped-def]
        self.app = app
        self.token = token.encode()

    def _ok(self, value: str | None) -> bool:
        return value is not None and hmac.compare_digest(value.encode(), self.token)

    async def __call__(self, scope, receive, send) -> None:  # type: ignore[no-untyped-def]
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        cookies = {}
        for part in headers.get("cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name:
                cookies[name] = value
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        given = query.get("token", [None])[0]
        if self._ok(cookies.get(COOKIE)):
            await self.app(scope, receive, send)
            return
        if self._ok(given):
            # remember it for the page's assets and websocket
            async def send_with_cookie(message):  # type: ignore[no-untyped-def]
                if message["type"] == "http.response.start":
                    hdrs = list(message.get("headers", []))
                    hdrs.append((b"set-cookie", f"{COOKIE}={given}; Path=/; HttpOnly; "
                                 "SameSite=Strict".encode("latin-1")))
                    message = {**message, "headers": hdrs}
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        path = scope.get("path", "/")
        wants_page = "text/html" in headers.get("accept", "")
        message = ("wrong token" if given is not None else
                   "This console is protected: enter the token it was started with.")
        body = (_FORM.format(message=html.escape(message), path=html.escape(path))
                if wants_page else "401: this console needs its token\n").encode()
        await send({"type": "http.response.start", "status": 401, "headers": [
            (b"content-type", b"text/html; charset=utf-8" if wants_page else b"text/plain"),
            (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
