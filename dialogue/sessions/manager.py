"""Sessions for the service: a cache of replayed sessions, one lock per session, the store.

Messages to one session are applied one at a time and in order (an asyncio lock per session).
Per-session state exists only for sessions that exist: a request for an unknown id is answered
404 before any lock or cache entry is made, and a lock lives only while requests hold it.
A request's model work, rendering and database write run together in one worker thread (one
hop off the event loop per request, not one per step), so the loop stays free while the model
works; the model itself is guarded by a bounded semaphore inside `Language`.
"""

from __future__ import annotations

import asyncio
import re
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Mapping
from contextlib import asynccontextmanager
from typing import Any

import anyio

import inference as inf
from dialogue.sessions.language import Language
from dialogue.sessions.session import (
    Event,
    NotFoundError,
    Session,
    SessionError,
    SessionSettings,
    UnavailableError,
    creation_event,
)
from dialogue.sessions.turns import Turn, begin
from dialogue.store.sql import EventStore, SequenceConflict

TurnFn = Callable[[Session, Language], Turn]
Render = Callable[[Turn], str]
Idem = tuple[str, str, int] | None

# What `uuid.uuid4().hex` makes: anything else names no session, and is refused before any
# lookup (the id is not echoed either: it may be 64 KB).
SESSION_ID = re.compile(r"[0-9a-f]{32}")
DOMAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


class NotReadyError(UnavailableError):
    """The language model is still loading."""

    def __init__(self) -> None:
        super().__init__("the language model is still loading; try again shortly")


class BusyError(UnavailableError):
    """More free-text requests are waiting for the model than it could read in good time."""

    def __init__(self) -> None:
        super().__init__("the language model is busy; try again shortly")


class SessionManager:
    def __init__(
        self,
        store: EventStore,
        render: Render,
        *,
        domains: Mapping[str, inf.Domain] | None = None,
        cache_size: int = 256,
        cache_cells: int = 32_000_000,
        turn_threads: int = 4,
        text_queue: int = 8,
    ) -> None:
        """`render` turns a turn into the response body, which is also what an Idempotency-Key
        stores, so both are the same bytes.

        Structured turns run on `turn_threads` worker threads: they are CPU work under one GIL,
        and more threads than that only contend (measured: 16 threads served 480-550 turns/s
        where 4 served 640). Requests with free text for the model run on their own threads, at
        most `text_queue` at once (running or waiting for the model); past that they get 503 at
        once rather than wait many model-seconds in line.

        `domains` are the domains a request may name (the shipped ones and those the operator
        listed, loaded once at start-up); `None` means the shipped ones."""
        if turn_threads < 1 or text_queue < 1:
            raise ValueError(
                f"turn_threads and text_queue must be >= 1, got {turn_threads}, {text_queue}"
            )
        self.store = store
        self.render = render
        self._turn_threads = anyio.CapacityLimiter(turn_threads)
        self._text_threads = anyio.CapacityLimiter(text_queue)
        self.domains: dict[str, inf.Domain] = dict(domains if domains is not None else {})
        if domains is None:
            self.domains = {n: inf.load_domain(n) for n in inf.shipped_domain_names()}
        self.language: Language | None = None
        self._cache: OrderedDict[str, tuple[Session, str | None]] = OrderedDict()
        self._cache_size = cache_size
        # The cache is bounded by the sessions' belief sizes too (about 32 bytes a cell,
        # measured): a few sessions on the largest domains must not hold gigabytes.
        self._cache_cells = cache_cells
        self._cells: dict[str, int] = {}
        # session id -> (its lock, how many requests hold or wait for it)
        self._locks: dict[str, tuple[asyncio.Lock, list[int]]] = {}
        self._cache_lock = threading.Lock()

    def require_language(self) -> Language:
        if self.language is None:
            raise NotReadyError()
        return self.language

    @asynccontextmanager
    async def _locked(self, session_id: str) -> AsyncIterator[None]:
        """The session's lock, made on first use and dropped when no request holds it."""
        entry = self._locks.get(session_id)
        if entry is None:
            entry = self._locks[session_id] = (asyncio.Lock(), [0])
        lock, users = entry
        users[0] += 1
        try:
            async with lock:
                yield
        finally:
            users[0] -= 1
            if users[0] == 0:
                self._locks.pop(session_id, None)

    # ------------------------------------------------------------------ create / read

    def resolve_domain(self, spec: str | dict[str, Any]) -> inf.Domain:
        """An inline domain object, or the name of a domain this server serves; never a path."""
        if isinstance(spec, dict):
            return inf.parse_domain(spec, source="request body")
        domain = self.domains.get(spec) if DOMAIN_NAME.fullmatch(spec) else None
        if domain is None:
            known = ", ".join(sorted(self.domains))
            raise SessionError(
                f"domain {_short(spec)}: unknown; name one of {known}, or post a domain inline"
            )
        return domain

    async def create(
        self,
        owner: str | None,
        domain: inf.Domain,
        settings: SessionSettings,
        order: list[str] | None,
        idem: Idem = None,
    ) -> str:
        """Create and store a session with its first proposal; returns the rendered turn."""

        def work() -> tuple[Turn, str]:
            session_id = uuid.uuid4().hex
            first = creation_event(domain, settings, tuple(order) if order is not None else None)
            first.created_at = time.time()
            session = Session.replay(session_id, [first])
            first.belief = session.last_belief
            turn = begin(session)  # proposes only: no model call
            body = self.render(turn)
            self.store.create(
                session_id, owner, domain.name, [first, *turn.events], _stored(idem, body)
            )
            return turn, body

        turn, body = await anyio.to_thread.run_sync(work, limiter=self._turn_threads)
        self._remember(turn.session, owner)
        return body

    async def get(self, session_id: str, owner: str | None, admin: bool = False) -> Session:
        if not SESSION_ID.fullmatch(session_id):
            raise NotFoundError(f"no session {_short(session_id)}")
        cached = self._cached(session_id)
        if cached is not None:
            session, session_owner = cached
        else:
            row = await anyio.to_thread.run_sync(self.store.session, session_id)
            if row is None:
                raise NotFoundError(f"no session {_short(session_id)}")
            events = await anyio.to_thread.run_sync(self.store.events, session_id)
            session = await anyio.to_thread.run_sync(Session.replay, session_id, events)
            session_owner = row.owner
            self._remember(session, session_owner)
        if not admin and session_owner != owner:
            raise NotFoundError(f"no session {_short(session_id)}")
        return session

    async def events(self, session_id: str, owner: str | None, admin: bool = False) -> list[Event]:
        await self.get(session_id, owner, admin)
        return await anyio.to_thread.run_sync(self.store.events, session_id)

    async def delete(self, session_id: str, owner: str | None, admin: bool = False) -> None:
        await self.get(session_id, owner, admin)  # 404 before any lock is made
        async with self._locked(session_id):
            await self.get(session_id, owner, admin)
            await anyio.to_thread.run_sync(self.store.delete, session_id)
            self._forget(session_id)

    # ------------------------------------------------------------------ turns

    async def run(
        self,
        session_id: str,
        owner: str | None,
        fn: TurnFn,
        admin: bool = False,
        idem: Idem = None,
        *,
        reads_text: bool = False,
    ) -> str:
        """Apply one request to a session: compute, render, store in one transaction, then swap
        the new state in; returns the rendered turn. `reads_text`: the request carries free
        text for the model to read (its own, bounded, threads)."""
        language = self.require_language()
        threads = self._text_threads if reads_text else self._turn_threads
        if reads_text and threads.available_tokens == 0:
            raise BusyError()
        await self.get(session_id, owner, admin)  # 404 before any lock is made
        async with self._locked(session_id):
            session = await self.get(session_id, owner, admin)

            def work() -> tuple[Turn, str]:
                turn = fn(session, language)
                body = self.render(turn)
                stored = _stored(idem, body)
                if turn.events:
                    self.store.append(session_id, turn.events, session.seq, stored)
                elif stored is not None:
                    self.store.remember_response(*stored)
                return turn, body

            try:
                turn, body = await anyio.to_thread.run_sync(work, limiter=threads)
            except SequenceConflict:
                # Another process wrote to this session: forget our copy so the next request
                # replays the log, and let the client retry.
                self._forget(session_id)
                raise
            owner_of = self._cached(session_id)
            self._remember(turn.session, owner_of[1] if owner_of else owner)
            return body

    # ------------------------------------------------------------------ cache

    def _cached(self, session_id: str) -> tuple[Session, str | None] | None:
        with self._cache_lock:
            item = self._cache.get(session_id)
            if item is not None:
                self._cache.move_to_end(session_id)
            return item

    def _remember(self, session: Session, owner: str | None) -> None:
        with self._cache_lock:
            self._cache[session.id] = (session, owner)
            self._cache.move_to_end(session.id)
            self._cells[session.id] = belief_cells(session)
            total = sum(self._cells.values())
            while len(self._cache) > 1 and (
                len(self._cache) > self._cache_size or total > self._cache_cells
            ):
                old, _ = self._cache.popitem(last=False)
                total -= self._cells.pop(old, 0)

    def _forget(self, session_id: str) -> None:
        with self._cache_lock:
            self._cache.pop(session_id, None)
            self._cells.pop(session_id, None)


def _stored(idem: Idem, body: str) -> tuple[str, str, int, str] | None:
    if idem is None:
        return None
    key, request_hash, status = idem
    return key, request_hash, status, body


def belief_cells(session: Session) -> int:
    """The size of the session's largest belief arrays: leaves x locations for a family,
    trees x objects for explicit trees (what `inference.domain.MAX_BELIEF_CELLS` bounds)."""
    domain = session.domain
    space = domain.hypotheses
    if isinstance(space, inf.TreeFamily):
        belief = session.belief
        leaves = getattr(getattr(belief, "structure", None), "total_leaves", 1)
        return max(1, int(leaves) * len(domain.locations))
    return max(1, len(space.trees) * len(domain.objects))


def _short(text: str, limit: int = 40) -> str:
    """A client's string quoted in an error, cut to `limit` characters."""
    return repr(text if len(text) <= limit else text[:limit] + "...")
