"""The guard in front of every /v1 request: who is asking, whether they may now, whether the
body fits.

A pure ASGI middleware so that oversized bodies are cut off while streaming and an overloaded
server answers 503 with Retry-After instead of queueing without bound.
"""

from __future__ import annotations

import math

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from dialogue.service.errors import error_body, send_json
from dialogue.service.security import KeyRing, RateLimiter


class GuardMiddleware:
    def __init__(
        self,
        app: ASGIApp,
        *,
        keys: KeyRing,
        limiter: RateLimiter,
        max_body: int,
        max_in_flight: int,
    ) -> None:
        self.app = app
        self.keys = keys
        self.limiter = limiter
        self.max_body = max_body
        self.max_in_flight = max_in_flight
        self.in_flight = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith("/v1"):
            await self.app(scope, receive, send)
            return
        headers = {
            k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])
        }
        state = scope.setdefault("state", {})
        if self.keys.enabled:
            presented = headers.get("x-api-key")
            auth = headers.get("authorization", "")
            if auth.lower().startswith("bearer "):
                presented = auth[7:].strip()
            principal = self.keys.authenticate(presented)
            if principal is None:
                await send_json(
                    send,
                    401,
                    error_body("a valid API key is required", "unauthorized"),
                    {"WWW-Authenticate": "Bearer"},
                )
                return
            state["owner"], state["admin"] = principal.name, principal.admin
            client = f"key:{principal.name}"
        else:
            client = f"ip:{(scope.get('client') or ('local', 0))[0]}"
        wait = self.limiter.acquire(client)
        if wait > 0:
            await send_json(
                send,
                429,
                error_body("rate limit exceeded", "rate_limited"),
                {"Retry-After": str(max(1, math.ceil(wait)))},
            )
            return
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await send_json(send, 413, self._too_large())
            return
        if self.in_flight >= self.max_in_flight:
            await send_json(
                send,
                503,
                error_body("the server is busy; retry shortly", "busy"),
                {"Retry-After": "1"},
            )
            return
        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body:
                    raise BodyTooLarge()
            return message

        self.in_flight += 1
        try:
            await self.app(scope, limited_receive, send)
        except BodyTooLarge:
            await send_json(send, 413, self._too_large())
        finally:
            self.in_flight -= 1

    def _too_large(self) -> dict[str, str]:
        return error_body(f"request body over {self.max_body} bytes", "body_too_large")


class BodyTooLarge(Exception):  # noqa: N818 - control flow inside the guard
    pass
