"""The guard in front of every /v1 request: who is asking, whether they may now, whether the
body fits, and a fair share of the server for each caller.

A pure ASGI middleware, in this order:
1. one credential, read one way: a repeated `X-API-Key` or `Authorization` header is a 400;
2. the key (401; after a burst of failures from one address, 429 without looking at the key);
3. the caller's rate limit (429): this process's buckets, or the deployment's, shared through
   PostgreSQL (`RateLimit.shared`, set at start-up), so N processes allow the configured rate
   and not N times it;
4. the body, read whole before the request takes any shared capacity: over the limit is 413
   (`Content-Length` or counted while streaming, chunked alike), slower than `body_timeout_s`
   is 408, so a stalled upload holds a connection but never a slot;
5. a slot: at most `max_in_flight` requests at once, and at most `max_in_flight_per_client` of
   them from one caller (a key, or an address with auth off), so one caller cannot starve the
   others; past either, 503 with Retry-After at once rather than a queue.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Protocol

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from dialogue.service.errors import error_body, send_json
from dialogue.service.security import KeyRing, RateLimiter


class BlockingLimiter(Protocol):
    def acquire(self, client: str) -> float: ...


class RateLimit:
    """The per-caller rate limit: `local` (this process's buckets) until `shared` is set to
    a limiter that blocks for a round trip to the database, which then runs off the loop."""

    def __init__(self, local: RateLimiter, *, threads: int = 4) -> None:
        self.local = local
        self.shared: BlockingLimiter | None = None
        self._thread_count = threads
        self._threads: anyio.CapacityLimiter | None = None

    async def acquire(self, client: str) -> float:
        shared = self.shared
        if shared is None:
            return self.local.acquire(client)
        if self._threads is None:  # made on the event loop, at the first request
            self._threads = anyio.CapacityLimiter(self._thread_count)
        return await anyio.to_thread.run_sync(shared.acquire, client, limiter=self._threads)


class GuardMiddleware:
    def __init__(
        self,
        app: ASGIApp,
        *,
        keys: KeyRing,
        limiter: RateLimit,
        auth_failures: RateLimiter,
        max_body: int,
        max_in_flight: int,
        max_in_flight_per_client: int,
        body_timeout_s: float,
    ) -> None:
        self.app = app
        self.keys = keys
        self.limiter = limiter
        self.auth_failures = auth_failures
        self.max_body = max_body
        self.max_in_flight = max_in_flight
        self.max_per_client = max_in_flight_per_client
        self.body_timeout_s = body_timeout_s
        self.in_flight = 0
        self.per_client: Counter[str] = Counter()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith("/v1"):
            await self.app(scope, receive, send)
            return
        raw = scope.get("headers", [])
        address = (scope.get("client") or ("local", 0))[0]
        if self.keys.enabled:
            client = await self._authenticate(scope, raw, address, send)
            if client is None:
                return
        else:
            client = f"ip:{address}"
        wait = await self.limiter.acquire(client)
        if wait > 0:
            await _too_many(send, wait)
            return
        body = await self._read_body(raw, receive, send)
        if body is None:
            return
        if self.in_flight >= self.max_in_flight or self.per_client[client] >= self.max_per_client:
            await send_json(
                send,
                503,
                error_body("the server is busy; retry shortly", "busy"),
                {"Retry-After": "1"},
            )
            return
        sent = False

        async def replay() -> Message:
            # The body once, as read; then whatever the client does next (a disconnect).
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        self.in_flight += 1
        self.per_client[client] += 1
        try:
            await self.app(scope, replay, send)
        finally:
            self.in_flight -= 1
            self.per_client[client] -= 1
            if self.per_client[client] <= 0:
                del self.per_client[client]

    async def _authenticate(
        self, scope: Scope, raw: list[tuple[bytes, bytes]], address: str, send: Send
    ) -> str | None:
        """The caller's name, or None once the refusal is sent."""
        api_keys = [v for k, v in raw if k == b"x-api-key"]
        auths = [v for k, v in raw if k == b"authorization"]
        if len(api_keys) > 1 or len(auths) > 1:
            await send_json(
                send, 400, error_body("send one credential header, once", "duplicate_credentials")
            )
            return None
        presented: str | None = api_keys[0].decode("latin-1") if api_keys else None
        if auths:
            auth = auths[0].decode("latin-1")
            if auth.lower().startswith("bearer "):
                bearer = auth[7:].strip()
                if presented is not None and presented != bearer:
                    await send_json(
                        send,
                        400,
                        error_body("X-API-Key and Authorization disagree", "duplicate_credentials"),
                    )
                    return None
                presented = bearer
        # An address that failed too often is not asked for keys at all until it cools down,
        # so guessing keys runs at the failure rate, not the request rate.
        blocked = self.auth_failures.wait(f"ip:{address}")
        if blocked > 0:
            await _too_many(send, blocked)
            return None
        principal = self.keys.authenticate(presented)
        if principal is None:
            self.auth_failures.acquire(f"ip:{address}")
            await send_json(
                send,
                401,
                error_body("a valid API key is required", "unauthorized"),
                {"WWW-Authenticate": "Bearer"},
            )
            return None
        state = scope.setdefault("state", {})
        state["owner"], state["admin"] = principal.name, principal.admin
        return f"key:{principal.name}"

    async def _read_body(
        self, raw: list[tuple[bytes, bytes]], receive: Receive, send: Send
    ) -> bytes | None:
        """The whole body, or None once a refusal is sent (or the client left)."""
        lengths = [v for k, v in raw if k == b"content-length"]
        if lengths and (
            len(lengths) > 1 or not lengths[0].isdigit() or int(lengths[0]) > self.max_body
        ):
            await send_json(send, 413, self._too_large())
            return None
        chunks: list[bytes] = []
        size = 0
        with anyio.move_on_after(self.body_timeout_s) as timer:
            while True:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return None
                chunk = message.get("body", b"")
                size += len(chunk)
                if size > self.max_body:
                    await send_json(send, 413, self._too_large(), {"Connection": "close"})
                    return None
                chunks.append(chunk)
                if not message.get("more_body", False):
                    break
        if timer.cancelled_caught:
            await send_json(
                send,
                408,
                error_body(f"the body did not arrive within {self.body_timeout_s:g} s", "timeout"),
                {"Connection": "close"},
            )
            return None
        return b"".join(chunks)

    def _too_large(self) -> dict[str, str]:
        return error_body(f"request body over {self.max_body} bytes", "body_too_large")


async def _too_many(send: Send, wait: float) -> None:
    await send_json(
        send,
        429,
        error_body("rate limit exceeded", "rate_limited"),
        {"Retry-After": str(max(1, math.ceil(wait)))},
    )
