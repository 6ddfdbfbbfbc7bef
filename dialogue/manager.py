"""Sessions for the service: a cache of replayed sessions, one lock per session, the store.

Messages to one session are applied one at a time and in order (an asyncio lock per session);
model and database work runs in worker threads, so the event loop stays free while the model
works, and the model itself is guarded by a bounded semaphore inside `Language`.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import anyio

import inference as inf
from dialogue.language import Language
from dialogue.session import (
    Event,
    NotFoundError,
    Session,
    SessionError,
    SessionSettings,
    creation_event,
)
from dialogue.store import EventStore, SequenceConflict
from dialogue.turns import Turn, begin

TurnFn = Callable[[Session, Language], Turn]


class NotReadyError(SessionError):
    def __init__(self) -> None:
        super().__init__("the language model is still loading; try again shortly", 503)


class SessionManager:
    def __init__(
        self, store: EventStore, *, domains_dir: Path | None = None, cache_size: int = 256
    ) -> None:
        self.store = store
        self.domains_dir = domains_dir
        self.language: Language | None = None
        self._cache: OrderedDict[str, tuple[Session, str | None]] = OrderedDict()
        self._cache_size = cache_size
        self._locks: dict[str, asyncio.Lock] = {}
        self._cache_lock = threading.Lock()

    def require_language(self) -> Language:
        if self.language is None:
            raise NotReadyError()
        return self.language

    def _lock(self, session_id: str) -> asyncio.Lock:
        lock = self._locks.get(session_id)
        if lock is None:
            lock = self._locks[session_id] = asyncio.Lock()
        return lock

    # ------------------------------------------------------------------ create / read

    def resolve_domain(self, spec: str | dict[str, Any]) -> inf.Domain:
        if isinstance(spec, dict):
            return inf.parse_domain(spec, source="request body")
        if "/" in spec or spec.endswith(".json"):
            raise SessionError(f"domain {spec!r}: name a shipped domain or post it inline")
        dirs = [self.domains_dir] if self.domains_dir else []
        return inf.load_domain(spec, extra_dirs=dirs)

    async def create(
        self,
        owner: str | None,
        domain: inf.Domain,
        settings: SessionSettings,
        order: list[str] | None,
        idem: tuple[str, str, int] | None = None,
        render: Callable[[Turn], str] | None = None,
    ) -> Turn:
        session_id = uuid.uuid4().hex
        first = creation_event(domain, settings, tuple(order) if order is not None else None)
        first.created_at = time.time()
        session = Session.replay(session_id, [first])
        first.belief = session.last_belief
        turn = await anyio.to_thread.run_sync(begin, session)  # proposes only: no model call
        events = [first, *turn.events]
        stored = _idem_tuple(idem, render, turn)
        await anyio.to_thread.run_sync(
            lambda: self.store.create(session_id, owner, domain.name, events, stored)
        )
        self._remember(turn.session, owner)
        return turn

    async def get(self, session_id: str, owner: str | None, admin: bool = False) -> Session:
        cached = self._cached(session_id)
        if cached is not None:
            session, session_owner = cached
        else:
            row = await anyio.to_thread.run_sync(self.store.session, session_id)
            if row is None:
                raise NotFoundError(f"no session {session_id!r}")
            events = await anyio.to_thread.run_sync(self.store.events, session_id)
            session = await anyio.to_thread.run_sync(Session.replay, session_id, events)
            session_owner = row.owner
            self._remember(session, session_owner)
        if not admin and session_owner != owner:
            raise NotFoundError(f"no session {session_id!r}")
        return session

    async def events(self, session_id: str, owner: str | None, admin: bool = False) -> list[Event]:
        await self.get(session_id, owner, admin)
        return await anyio.to_thread.run_sync(self.store.events, session_id)

    async def delete(self, session_id: str, owner: str | None, admin: bool = False) -> None:
        async with self._lock(session_id):
            await self.get(session_id, owner, admin)
            await anyio.to_thread.run_sync(self.store.delete, session_id)
            with self._cache_lock:
                self._cache.pop(session_id, None)

    # ------------------------------------------------------------------ turns

    async def run(
        self,
        session_id: str,
        owner: str | None,
        fn: TurnFn,
        admin: bool = False,
        idem: tuple[str, str, int] | None = None,
        render: Callable[[Turn], str] | None = None,
    ) -> Turn:
        """Apply one request to a session: compute, store in one transaction, then swap in."""
        language = self.require_language()
        async with self._lock(session_id):
            session = await self.get(session_id, owner, admin)
            turn = await anyio.to_thread.run_sync(fn, session, language)
            stored = _idem_tuple(idem, render, turn)
            try:
                if turn.events:
                    await anyio.to_thread.run_sync(
                        lambda: self.store.append(session_id, turn.events, session.seq, stored)
                    )
                elif stored is not None:
                    await anyio.to_thread.run_sync(lambda: self.store.remember_response(*stored))
            except SequenceConflict:
                # Another process wrote to this session: forget our copy so the next request
                # replays the log, and let the client retry.
                with self._cache_lock:
                    self._cache.pop(session_id, None)
                raise
            owner_of = self._cached(session_id)
            self._remember(turn.session, owner_of[1] if owner_of else owner)
            return turn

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
            while len(self._cache) > self._cache_size:
                old, _ = self._cache.popitem(last=False)
                lock = self._locks.get(old)
                if lock is not None and not lock.locked():
                    self._locks.pop(old, None)


def _idem_tuple(
    idem: tuple[str, str, int] | None, render: Callable[[Turn], str] | None, turn: Turn
) -> tuple[str, str, int, str] | None:
    if idem is None or render is None:
        return None
    key, request_hash, status = idem
    return key, request_hash, status, render(turn)
