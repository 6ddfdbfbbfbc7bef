"""The dependencies of the routes, each named once with `Annotated`.

- `ManagerDep`: the session manager of this app;
- `PrincipalDep`: who is calling (the key the guard authenticated; auth off: everyone is one
  anonymous owner) and whether that key is an admin's;
- `IdempotencyDep`: the request's Idempotency-Key, if it has one.

They are `async def` because FastAPI runs a plain `def` dependency in the thread pool: a thread
hop per request for an attribute read.
"""

from __future__ import annotations

import hashlib
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated

import anyio
from fastapi import Depends, Request

from dialogue.sessions.manager import SessionManager
from dialogue.sessions.session import ConflictError, SessionError


async def get_manager(request: Request) -> SessionManager:
    manager: SessionManager = request.app.state.manager
    return manager


ManagerDep = Annotated[SessionManager, Depends(get_manager)]


@dataclass(frozen=True, slots=True)
class Caller:
    """The principal of a request: `owner` is the key's name (None with auth off)."""

    owner: str | None
    admin: bool


async def get_principal(request: Request) -> Caller:
    # The guard middleware authenticated the key and left its name here (see guard.py).
    return Caller(
        owner=getattr(request.state, "owner", None),
        admin=bool(getattr(request.state, "admin", False)),
    )


PrincipalDep = Annotated[Caller, Depends(get_principal)]


class Replay(Exception):
    """A stored response to send again for a repeated Idempotency-Key."""

    def __init__(self, status: int, body: str) -> None:
        self.status = status
        self.body = body


@dataclass(frozen=True, slots=True)
class Idempotency:
    key: str
    request_hash: str

    def stored(self, status: int) -> tuple[str, str, int]:
        return self.key, self.request_hash, status


async def get_idempotency(
    request: Request, manager: ManagerDep, caller: PrincipalDep
) -> AsyncIterator[Idempotency | None]:
    """Same key and body: the stored response again; other body: 422; still running: 409."""
    key = request.headers.get("idempotency-key")
    if key is None:
        yield None
        return
    if not 1 <= len(key) <= 200 or not key.isprintable():
        raise SessionError("Idempotency-Key must be 1 to 200 printable characters")
    body = await request.body()
    digest = hashlib.sha256(
        request.method.encode() + b" " + request.url.path.encode() + b"\n" + body
    ).hexdigest()
    scoped = f"{caller.owner or '-'}:{key}"
    stored = await anyio.to_thread.run_sync(manager.store.stored_response, scoped)
    if stored is not None:
        if stored.request_hash != digest:
            raise SessionError("this Idempotency-Key was used with a different request body")
        raise Replay(stored.status, stored.body)
    in_flight: set[str] = request.app.state.in_flight_keys
    if scoped in in_flight:
        raise ConflictError("a request with this Idempotency-Key is still in flight")
    in_flight.add(scoped)
    try:
        yield Idempotency(scoped, digest)
    finally:
        in_flight.discard(scoped)


IdempotencyDep = Annotated[Idempotency | None, Depends(get_idempotency)]
