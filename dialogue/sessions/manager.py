"""Sessions for the service: a cache of replayed sessions, one lock per session, the store.

Any process may serve any request for any session: several server processes can share one
database. Before a cached session is used it is checked against the database's last event
number (one indexed query, `EventStore.head`); a stale copy catches up by applying only the
events it lacks, and a deleted session is forgotten and answered 404. Measured against keeping
no cache: the check costs about as much as one tiny query, a replay of a session's log costs
milliseconds that grow with the log (`python -m evals.bench_store`).

Messages to one session are applied one at a time and in order within this process (an
asyncio lock per session, alive only while requests hold it); across processes the database
serialises the writes (`EventStore.append` is a compare-and-set on the event number). A write
that loses that race is computed again on the fresh state, up to `conflict_retries` times,
before a `SequenceConflict` reaches the client. A request's check, model work, rendering and
database write run together in one worker thread (one hop off the event loop per request), so
the loop stays free while the model works; the model itself is guarded by a bounded semaphore
inside `Language`.

Structured turns need no model: until the model has loaded they are served with template
wording; free-text turns get `NotReadyError` (503) until it has.
"""

from __future__ import annotations

import asyncio
import random
import re
import threading
import time
import uuid
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from contextlib import asynccontextmanager
from typing import Any, Protocol

import anyio

import inference as inf
from dialogue.sessions.acts import pending_reading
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
from dialogue.store.sql import (
    DuplicateRequest,
    EventStore,
    SequenceConflict,
    SessionGone,
    SessionHead,
)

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


class TurnObserver(Protocol):
    """What the manager reports as it goes (the service counts it for /metrics): each turn
    stored with its events, each write computed again after losing a race, each one that still
    lost, and the number of free-text requests waiting for or in the model."""

    def turn_done(self, reads_text: bool, events: Sequence[Event]) -> None: ...

    def conflict_retry(self) -> None: ...

    def conflict_escaped(self) -> None: ...

    def text_queue(self, depth: int) -> None: ...


class NoObserver:
    def turn_done(self, reads_text: bool, events: Sequence[Event]) -> None:
        pass

    def conflict_retry(self) -> None:
        pass

    def conflict_escaped(self) -> None:
        pass

    def text_queue(self, depth: int) -> None:
        pass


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
        conflict_retries: int = 5,
        observer: TurnObserver | None = None,
    ) -> None:
        """`render` turns a turn into the response body, which is also what an Idempotency-Key
        stores, so both are the same bytes.

        Structured turns run on `turn_threads` worker threads: they are CPU work under one GIL,
        and more threads than that only contend (measured: 16 threads served 480-550 turns/s
        where 4 served 640). Requests with free text for the model run on their own threads, at
        most `text_queue` at once (running or waiting for the model); past that they get 503 at
        once rather than wait many model-seconds in line.

        `domains` are the domains a request may name (the shipped ones and those the operator
        listed, loaded once at start-up); `None` means the shipped ones.

        `conflict_retries`: how many times a write that lost the race for a session to another
        process is computed again on the fresh state before the conflict reaches the client."""
        if turn_threads < 1 or text_queue < 1:
            raise ValueError(
                f"turn_threads and text_queue must be >= 1, got {turn_threads}, {text_queue}"
            )
        if not 0 <= conflict_retries <= 100:
            raise ValueError(f"conflict_retries must be 0 to 100, got {conflict_retries}")
        self._conflict_retries = conflict_retries
        self.observer: TurnObserver = observer or NoObserver()
        self.store = store
        self.render = render
        self._turn_threads = anyio.CapacityLimiter(turn_threads)
        self._text_threads = anyio.CapacityLimiter(text_queue)
        self._text_depth = 0  # free-text requests here, waiting for or in the model
        self.domains: dict[str, inf.Domain] = dict(domains if domains is not None else {})
        if domains is None:
            self.domains = {n: inf.load_domain(n) for n in inf.shipped_domain_names()}
        self.language: Language | None = None
        # Before the model has loaded, structured turns word their questions by template.
        self._templates = Language(None)
        self._cache: OrderedDict[str, tuple[Session, str | None]] = OrderedDict()
        self._cache_size = cache_size
        # The cache is bounded by the sessions' belief sizes too (about 32 bytes a cell,
        # measured): a few sessions on the largest domains must not hold gigabytes.
        self._cache_cells = cache_cells
        self._cells: dict[str, int] = {}
        # session id -> (its lock, how many requests hold or wait for it)
        self._locks: dict[str, tuple[asyncio.Lock, list[int]]] = {}
        self._cache_lock = threading.Lock()

    def language_for(self, reads_text: bool) -> Language:
        """The model's Language once loaded; before that templates for structured turns, and
        NotReadyError for free text, which needs the model to be read."""
        if self.language is not None:
            return self.language
        if reads_text:
            raise NotReadyError()
        return self._templates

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
        """The session as the database has it now (the cached copy, checked and caught up)."""
        _check_id(session_id)
        session, _ = await anyio.to_thread.run_sync(self._fresh, session_id, owner, admin)
        return session

    async def events(self, session_id: str, owner: str | None, admin: bool = False) -> list[Event]:
        _check_id(session_id)

        def read() -> list[Event]:
            self._head(session_id, owner, admin)
            return self.store.events(session_id)

        return await anyio.to_thread.run_sync(read)

    async def delete(
        self, session_id: str, owner: str | None, admin: bool = False, idem: Idem = None
    ) -> None:
        """Delete the session, storing the 204 under `idem` in the same transaction; a repeat
        of a delete another process has applied raises DuplicateRequest with its response."""
        _check_id(session_id)

        def work() -> None:
            try:
                self._head(session_id, owner, admin)
            except NotFoundError:
                self._raise_if_stored(idem)
                raise
            deleted = self.store.delete(session_id, _stored(idem, ""))
            self._forget(session_id)
            if not deleted:  # another process deleted it meanwhile
                self._raise_if_stored(idem)
                raise NotFoundError(f"no session {_short(session_id)}")

        async with self._locked(session_id):
            await anyio.to_thread.run_sync(work)

    def _raise_if_stored(self, idem: Idem) -> None:
        """DuplicateRequest if a request under this idempotency key was stored meanwhile."""
        if idem is not None:
            prior = self.store.stored_response(idem[0])
            if prior is not None:
                raise DuplicateRequest(idem[0], idem[1], prior)

    def _head(self, session_id: str, owner: str | None, admin: bool) -> SessionHead:
        """The live session's head, checked against the caller (NotFoundError otherwise)."""
        head = self.store.head(session_id)
        if head is None:
            self._forget(session_id)
            raise NotFoundError(f"no session {_short(session_id)}")
        if not admin and head.owner != owner:
            raise NotFoundError(f"no session {_short(session_id)}")
        return head

    def _fresh(self, session_id: str, owner: str | None, admin: bool) -> tuple[Session, str | None]:
        """The session at the database's last event, and its owner (runs in a worker thread).
        The cached copy is used if it is current, caught up if it is behind, replayed whole
        from the log if there is none."""
        head = self._head(session_id, owner, admin)
        cached = self._cached(session_id)
        session = cached[0] if cached is not None else None
        if session is not None and session.seq == head.last_seq:
            return session, head.owner
        if session is not None and session.seq < head.last_seq:
            newer = self.store.events(session_id, after=session.seq)
            session = session.copy()
            for event in newer:
                session.apply(event)
        else:
            session = Session.replay(session_id, self.store.events(session_id))
        self._remember(session, head.owner)
        return session, head.owner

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
        """Apply one request to a session: compute on the current state, render, store in one
        transaction, then swap the new state in; returns the rendered turn. A write that lost
        the race to another process is computed again on the fresh state (bounded); one whose
        idempotency key the other process stored meanwhile raises DuplicateRequest with that
        response. `reads_text`: the request carries free text for the model to read (its own,
        bounded, threads)."""
        _check_id(session_id)
        language = self.language_for(reads_text)
        threads = self._text_threads if reads_text else self._turn_threads
        if reads_text and threads.available_tokens == 0:
            raise BusyError()

        def work() -> str:
            for attempt in range(self._conflict_retries + 1):
                session, session_owner = self._fresh(session_id, owner, admin)
                turn = fn(session, language)
                body = self.render(turn)
                stored = _stored(idem, body)
                try:
                    if turn.events:
                        self.store.append(session_id, turn.events, session.seq, stored)
                    elif stored is not None:
                        self.store.remember_response(*stored)
                except SessionGone:
                    self._forget(session_id)
                    raise NotFoundError(f"no session {_short(session_id)}") from None
                except SequenceConflict:
                    # Another process wrote to this session after our check (perhaps this
                    # very request, under its idempotency key: then its response is replayed).
                    self._raise_if_stored(idem)
                    if attempt == self._conflict_retries:
                        self.observer.conflict_escaped()
                        raise
                    self.observer.conflict_retry()
                    # a little jitter, so that two processes do not collide again in step
                    time.sleep(random.uniform(0.0, 0.002 * (attempt + 1)))
                    continue
                self._remember(turn.session, session_owner)
                self.observer.turn_done(reads_text, turn.events)
                pending = turn.session.pending
                others = self._text_depth - int(reads_text)  # free text waiting for the model
                if pending is not None and turn.events and others == 0:
                    # The person reads the question now: the model starts on its reading. Not
                    # while other messages wait for the model: there it would only delay them
                    # (`evals.load_test --chat`, docs/parsing.md#reading-while-the-person-answers).
                    language.prepare(*pending_reading(turn.session.domain, pending))
                return body
            raise AssertionError("unreachable: the last attempt returns or raises")

        if not reads_text:
            async with self._locked(session_id):
                return await anyio.to_thread.run_sync(work, limiter=threads)
        self._text_depth += 1
        self.observer.text_queue(self._text_depth)
        try:
            async with self._locked(session_id):
                return await anyio.to_thread.run_sync(work, limiter=threads)
        finally:
            self._text_depth -= 1
            self.observer.text_queue(self._text_depth)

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


def _check_id(session_id: str) -> None:
    if not SESSION_ID.fullmatch(session_id):
        raise NotFoundError(f"no session {_short(session_id)}")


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
