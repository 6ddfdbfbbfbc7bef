"""The web layer's own rules: which Host names are served, how big a request head may be, and
the hardening headers.

- With auth off the server is for this machine only, so only loopback Host values are served:
  a web page elsewhere cannot drive it through DNS rebinding (its requests carry its own name);
- every response carries a strict CSP (the page has no inline script or style),
  `X-Content-Type-Options: nosniff`, `frame-ancestors 'none'` and a Referrer-Policy.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from dialogue.service.errors import error_body, send_json

CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
    "frame-ancestors 'none'"
)
# FastAPI's API explorer pages load their script from a CDN and start it inline.
_EXPLORER_PATHS = ("/docs", "/redoc")
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
    (b"cross-origin-opener-policy", b"same-origin"),
]
LOOPBACK_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})


def host_name(host: str) -> str:
    """The name in a Host header, without its port: 'example.com:80' and '[::1]:80' alike."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    name, _, port = host.rpartition(":")
    return name if name and port.isdigit() else host


class SecurityHeadersMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = list(SECURITY_HEADERS)
        if not scope["path"].startswith(_EXPLORER_PATHS):
            extra.append((b"content-security-policy", CSP.encode()))

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class LoopbackHostMiddleware:
    """With auth off: a request whose Host is not a loopback name (or one of `extra`) is 421."""

    def __init__(self, app: ASGIApp, *, extra: frozenset[str] = frozenset()) -> None:
        self.app = app
        self.allowed = LOOPBACK_HOSTS | {h.lower() for h in extra}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        hosts = [v for k, v in scope.get("headers", []) if k == b"host"]
        if len(hosts) != 1 or host_name(hosts[0].decode("latin-1")) not in self.allowed:
            await send_json(
                send,
                421,
                error_body(
                    "this server has no API keys and answers only to localhost", "wrong_host"
                ),
            )
            return
        await self.app(scope, receive, send)


class HeaderLimitMiddleware:
    """A request head over `max_bytes` or `max_count` headers is 431. The server (h11) refuses
    a head that arrives in several reads past the same size; this catches one read's worth."""

    def __init__(self, app: ASGIApp, *, max_bytes: int, max_count: int = 100) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.max_count = max_count

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            headers = scope.get("headers", [])
            size = len(scope.get("raw_path") or b"") + len(scope.get("query_string") or b"")
            size += sum(len(k) + len(v) + 4 for k, v in headers)
            if len(headers) > self.max_count or size > self.max_bytes:
                await send_json(
                    send,
                    431,
                    error_body(
                        f"request headers over {self.max_bytes} bytes or {self.max_count} headers",
                        "headers_too_large",
                    ),
                    {"Connection": "close"},
                )
                return
        await self.app(scope, receive, send)
