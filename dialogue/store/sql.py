"""The event log in a SQL database (SQLite by default, PostgreSQL by URL), through SQLAlchemy.

Each request's events are written in one transaction, committed before the response is sent.
SQLite runs in WAL mode with synchronous=NORMAL by default, so an acknowledged event survives
`kill -9` of the server (FULL, a setting, also survives power loss). SQLite has one writer at a
time: this process's writers take turns on a lock rather than in SQLite's busy-wait sleeps.

Many server processes may share one database. Writes to one session are serialised by the
database: an append locks the session's row (PostgreSQL `SELECT ... FOR UPDATE`; SQLite takes its
one write lock with `BEGIN IMMEDIATE`), refuses a deleted session, and commits only if the log is
still at the event number the caller's state was computed from (a compare-and-set on the
sequence, backed by the unique `(session_id, seq)` index). `head` reads that number in one
indexed query, so a process can check its cached copy of a session before using it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    Column,
    Float,
    ForeignKey,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
    bindparam,
    create_engine,
    event,
    func,
    insert,
    select,
    text,
    update,
)
from sqlalchemy.engine import Connection, Engine, make_url
from sqlalchemy.exc import DataError, IntegrityError, SQLAlchemyError

from dialogue._errors import DialogueError
from dialogue.sessions.session import Event

metadata = MetaData()

sessions = Table(
    "sessions",
    metadata,
    Column("id", String(64), primary_key=True),
    Column("owner", String(128), nullable=True, index=True),
    Column("domain", String(200), nullable=False),
    Column("created_at", Float, nullable=False),
    Column("deleted_at", Float, nullable=True),
)

events = Table(
    "events",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("session_id", String(64), ForeignKey("sessions.id"), nullable=False),
    Column("seq", Integer, nullable=False),
    Column("type", String(32), nullable=False),
    Column("payload", Text, nullable=False),
    Column("belief", Text, nullable=False),
    Column("created_at", Float, nullable=False),
    UniqueConstraint("session_id", "seq", name="uq_event_seq"),
)

idempotency = Table(
    "idempotency",
    metadata,
    Column("key", String(300), primary_key=True),
    Column("request_hash", String(64), nullable=False),
    Column("status", Integer, nullable=False),
    Column("response", Text, nullable=False),
    Column("created_at", Float, nullable=False),
)


# The hot statements, built once (SQLAlchemy still caches their compiled form per dialect).
_INSERT_EVENT = insert(events)
# A live session's owner and last event number, in one query: the primary key finds the row and
# the unique (session_id, seq) index gives the maximum without reading the log.
_HEAD = select(
    sessions.c.owner,
    select(func.max(events.c.seq))
    .where(events.c.session_id == sessions.c.id)
    .scalar_subquery()
    .label("last_seq"),
).where(sessions.c.id == bindparam("session_id"), sessions.c.deleted_at.is_(None))
# The row every writer of one session locks first (a no-op clause on SQLite, which has one
# writer at a time anyway), so appends and the delete of a session take turns; with it, in the
# same round trip, whether the session is deleted and its last event number.
_LOCK_SESSION = (
    select(
        sessions.c.deleted_at,
        select(func.max(events.c.seq))
        .where(events.c.session_id == sessions.c.id)
        .scalar_subquery()
        .label("last_seq"),
    )
    .where(sessions.c.id == bindparam("session_id"))
    .with_for_update(of=sessions)
)


log = logging.getLogger("clarify.store")


class StoreError(DialogueError):
    """The database failed or refused a write. The message is short and names no SQL, no bound
    values and no driver text: those go to the log only."""


class SequenceConflict(StoreError):
    """Another writer appended to the session first (the caller's state is stale)."""


class SessionGone(StoreError):
    """The session was deleted (or never existed) by the time the write took its lock."""


class DuplicateRequest(StoreError):
    """Another request with the same idempotency key committed first; `stored` is what it
    stored (None if it is not readable now), so the caller can answer with that response.
    `request_hash` is this request's, to tell a true repeat from a key reused."""

    def __init__(self, key: str, request_hash: str, stored: StoredResponse | None) -> None:
        super().__init__("a request with this Idempotency-Key was applied meanwhile")
        self.key = key
        self.request_hash = request_hash
        self.stored = stored


class RejectedValueError(StoreError):
    """The database refused a value (too long, a NUL byte): sending it again cannot succeed."""


def _failed(what: str, exc: SQLAlchemyError) -> StoreError:
    """The error to raise for a failed statement; the driver's full text is logged, not kept."""
    log.warning("%s failed: %s", what, exc.__class__.__name__, exc_info=exc)
    if isinstance(exc, DataError):
        return RejectedValueError(f"{what}: the database refused a value")
    return StoreError(f"{what}: the database failed; try again")


@dataclass(frozen=True, slots=True)
class SessionRow:
    id: str
    owner: str | None
    domain: str
    created_at: float
    event_count: int


@dataclass(frozen=True, slots=True)
class StoredResponse:
    request_hash: str
    status: int
    body: str


@dataclass(frozen=True, slots=True)
class SessionHead:
    """What a cached copy of a session is checked against: its owner and last event number."""

    owner: str | None
    last_seq: int


class EventStore:
    def __init__(
        self,
        url: str,
        *,
        sqlite_synchronous: str = "NORMAL",
        pool_size: int = 5,
        max_overflow: int = 5,
        pool_timeout_s: float = 10.0,
    ) -> None:
        """`pool_size` + `max_overflow` bound this process's connections to a database server
        (not SQLite); a request that finds them all busy for `pool_timeout_s` fails with 503."""
        self.url = url
        mode = sqlite_synchronous.upper()
        if mode not in ("NORMAL", "FULL", "EXTRA"):
            raise StoreError(f"sqlite synchronous must be NORMAL, FULL or EXTRA, got {mode!r}")
        if pool_size < 1 or max_overflow < 0 or not pool_timeout_s > 0:
            raise StoreError(
                "the pool needs pool_size >= 1, max_overflow >= 0 and a positive timeout, got "
                f"{pool_size}, {max_overflow}, {pool_timeout_s}"
            )
        options = _pool_options(url, pool_size, max_overflow, pool_timeout_s)
        try:
            self.engine: Engine = create_engine(url, future=True, **options)
        except (SQLAlchemyError, ValueError, TypeError) as exc:
            # start-up, for the operator: the URL (its password hidden) and the reason
            raise StoreError(f"cannot open database {_safe_url(url)}: {exc}") from exc
        sqlite = self.engine.dialect.name == "sqlite"
        self._writer_lock = threading.Lock() if sqlite else None
        self._writer: Connection | None = None
        if sqlite:
            event.listen(self.engine, "connect", lambda conn, _record: _sqlite_pragmas(conn, mode))
        try:
            with self.engine.connect() as conn, conn.begin():
                # Several processes may start at once on a new database: one creates the
                # tables, the others wait for it and then find them.
                schema_lock(conn)
                metadata.create_all(conn)
        except SQLAlchemyError as exc:
            raise StoreError(f"cannot create tables in {_safe_url(url)}: {exc}") from exc

    def close(self) -> None:
        if self._writer_lock is not None:
            with self._writer_lock:
                if self._writer is not None:
                    self._writer.close()
                    self._writer = None
        self.engine.dispose()

    @contextlib.contextmanager
    def _writing(self) -> Iterator[Connection]:
        """One write transaction. SQLite has a single writer anyway, so this process keeps one
        writer connection and its writers take turns on a lock: no busy-wait sleeps inside
        SQLite and no pool checkout per write. Other databases: a pooled connection."""
        if self._writer_lock is None:
            with self.engine.begin() as conn:
                yield conn
            return
        with self._writer_lock:
            if self._writer is None or self._writer.closed or self._writer.invalidated:
                self._writer = self.engine.connect()
            with self._writer.begin():
                # Other processes may write to the same file: take SQLite's write lock now, so
                # that what this transaction reads (the last event, the deletion) is what it
                # writes after; without it the read would run before the lock.
                self._writer.exec_driver_sql("BEGIN IMMEDIATE")
                yield self._writer

    def ping(self) -> bool:
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except SQLAlchemyError:
            return False
        return True

    # -------------------------------------------------------------- writes

    def create(
        self,
        session_id: str,
        owner: str | None,
        domain: str,
        new_events: Sequence[Event],
        idem: tuple[str, str, int, str] | None = None,
    ) -> None:
        now = time.time()
        try:
            with self._writing() as conn:
                conn.execute(
                    insert(sessions).values(
                        id=session_id, owner=owner, domain=domain, created_at=now
                    )
                )
                self._insert_events(conn, session_id, new_events, now)
                self._remember(conn, idem, now)
        except IntegrityError as exc:
            self._raise_duplicate(idem, exc)
            raise _failed("creating the session", exc) from exc
        except SQLAlchemyError as exc:
            raise _failed("creating the session", exc) from exc

    def append(
        self,
        session_id: str,
        new_events: Sequence[Event],
        after_seq: int,
        idem: tuple[str, str, int, str] | None = None,
    ) -> None:
        """Append events that follow `after_seq`; fails whole if anyone else wrote first
        (`SequenceConflict`), if the session is deleted (`SessionGone`), or if another request
        with the same idempotency key was stored first (`DuplicateRequest`)."""
        now = time.time()
        try:
            with self._writing() as conn:
                row = conn.execute(_LOCK_SESSION, {"session_id": session_id}).first()
                if row is None or row.deleted_at is not None:
                    raise SessionGone(f"session {session_id} is deleted")
                last = row.last_seq
                if last != after_seq:
                    raise SequenceConflict(
                        f"session {session_id} is at event {last}, not {after_seq}"
                    )
                self._insert_events(conn, session_id, new_events, now)
                self._remember(conn, idem, now)
        except IntegrityError as exc:
            self._raise_duplicate(idem, exc)
            raise SequenceConflict("the session changed meanwhile; send the request again") from exc
        except SQLAlchemyError as exc:
            raise _failed("appending events", exc) from exc

    def _raise_duplicate(self, idem: tuple[str, str, int, str] | None, exc: IntegrityError) -> None:
        """If the write failed because its idempotency key was stored meanwhile (by another
        process), raise DuplicateRequest with what was stored; else return."""
        if idem is None:
            return
        stored = self.stored_response(idem[0])
        if stored is not None:
            raise DuplicateRequest(idem[0], idem[1], stored) from exc

    def delete(self, session_id: str, idem: tuple[str, str, int, str] | None = None) -> bool:
        """Mark the session deleted (and store `idem`'s response with it); False if it was
        deleted already, or is unknown."""
        now = time.time()
        try:
            with self._writing() as conn:
                result = conn.execute(
                    update(sessions)
                    .where(sessions.c.id == session_id, sessions.c.deleted_at.is_(None))
                    .values(deleted_at=now)
                )
                if result.rowcount:
                    self._remember(conn, idem, now)
        except IntegrityError as exc:
            self._raise_duplicate(idem, exc)
            raise _failed("deleting the session", exc) from exc
        except SQLAlchemyError as exc:
            raise _failed("deleting the session", exc) from exc
        return bool(result.rowcount)

    @staticmethod
    def _insert_events(
        conn: Connection, session_id: str, new_events: Sequence[Event], now: float
    ) -> None:
        if new_events:
            conn.execute(
                _INSERT_EVENT,
                [
                    {
                        "session_id": session_id,
                        "seq": e.seq,
                        "type": e.type,
                        "payload": json.dumps(e.payload, separators=(",", ":")),
                        "belief": json.dumps(e.belief, separators=(",", ":")),
                        "created_at": e.created_at or now,
                    }
                    for e in new_events
                ],
            )

    @staticmethod
    def _remember(conn: Connection, idem: tuple[str, str, int, str] | None, now: float) -> None:
        if idem is not None:
            key, request_hash, status, body = idem
            conn.execute(
                insert(idempotency).values(
                    key=key, request_hash=request_hash, status=status, response=body, created_at=now
                )
            )

    # -------------------------------------------------------------- reads

    @contextlib.contextmanager
    def _reading(self, what: str) -> Iterator[Connection]:
        try:
            with self.engine.connect() as conn:
                yield conn
        except SQLAlchemyError as exc:
            raise _failed(what, exc) from exc

    def head(self, session_id: str) -> SessionHead | None:
        """The owner and last event number of a live session; None if deleted or unknown."""
        with self._reading("reading the session") as conn:
            row = conn.execute(_HEAD, {"session_id": session_id}).first()
        if row is None:
            return None
        return SessionHead(row.owner, int(row.last_seq or 0))

    def session(self, session_id: str) -> SessionRow | None:
        with self._reading("reading the session") as conn:
            row = conn.execute(
                select(sessions).where(sessions.c.id == session_id, sessions.c.deleted_at.is_(None))
            ).first()
            if row is None:
                return None
            count = conn.execute(
                select(func.count()).where(events.c.session_id == session_id)
            ).scalar_one()
        return SessionRow(row.id, row.owner, row.domain, row.created_at, int(count))

    def list_sessions(
        self, owner: str | None, all_owners: bool, limit: int = 100, offset: int = 0
    ) -> list[SessionRow]:
        counts = (
            select(events.c.session_id, func.count().label("n"))
            .group_by(events.c.session_id)
            .subquery()
        )
        query = (
            select(sessions, counts.c.n)
            .join(counts, counts.c.session_id == sessions.c.id)
            .where(sessions.c.deleted_at.is_(None))
            .order_by(sessions.c.created_at.desc())
            .limit(limit)
            .offset(offset)
        )
        if not all_owners:
            query = query.where(
                sessions.c.owner.is_(None) if owner is None else sessions.c.owner == owner
            )
        with self._reading("listing sessions") as conn:
            rows = conn.execute(query).all()
        return [SessionRow(r.id, r.owner, r.domain, r.created_at, int(r.n)) for r in rows]

    def events(self, session_id: str, after: int = 0) -> list[Event]:
        """The session's events in order, those after event number `after` only."""
        with self._reading("reading events") as conn:
            rows = conn.execute(
                select(events)
                .where(events.c.session_id == session_id, events.c.seq > after)
                .order_by(events.c.seq)
            ).all()
        return [
            Event(r.seq, r.type, json.loads(r.payload), json.loads(r.belief), r.created_at)
            for r in rows
        ]

    def stored_response(self, key: str) -> StoredResponse | None:
        with self._reading("reading a stored response") as conn:
            row = conn.execute(select(idempotency).where(idempotency.c.key == key)).first()
        return None if row is None else StoredResponse(row.request_hash, row.status, row.response)

    def remember_response(self, key: str, request_hash: str, status: int, body: str) -> None:
        """For requests that write no events (kept with the events otherwise)."""
        try:
            with self._writing() as conn:
                self._remember(conn, (key, request_hash, status, body), time.time())
        except IntegrityError:
            pass


# The key of the PostgreSQL advisory lock taken while creating tables ("clarify" in ASCII).
SCHEMA_LOCK_KEY = 0x636C61726966


def schema_lock(conn: Connection) -> None:
    """Lock out other processes creating tables until this transaction ends."""
    if conn.dialect.name == "sqlite":
        conn.exec_driver_sql("BEGIN IMMEDIATE")
    elif conn.dialect.name == "postgresql":
        conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": SCHEMA_LOCK_KEY})


def _safe_url(url: str) -> str:
    try:
        return repr(make_url(url).render_as_string(hide_password=True))
    except (SQLAlchemyError, ValueError):
        return "(unparsable URL)"


def _pool_options(
    url: str, pool_size: int, max_overflow: int, pool_timeout_s: float
) -> dict[str, Any]:
    """A server's connections can go stale (pre-ping) and count against its connection limit
    (the pool is bounded by the settings); a local SQLite file's cannot, and it gets enough
    pooled connections for the worker threads that none is opened per request."""
    try:
        parsed = make_url(url)
    except (SQLAlchemyError, ValueError):
        return {}  # create_engine names the problem
    if parsed.get_backend_name() != "sqlite":
        return {
            "pool_pre_ping": True,
            "pool_size": pool_size,
            "max_overflow": max_overflow,
            "pool_timeout": pool_timeout_s,
        }
    if parsed.database in (None, "", ":memory:"):
        return {}
    return {"pool_size": 16, "max_overflow": 48}


def _sqlite_pragmas(dbapi_connection: Any, synchronous: str) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    # In WAL mode NORMAL keeps every committed transaction through a crash or kill -9 of the
    # process (the WAL lives in the OS page cache); FULL adds an fsync per commit for power loss.
    cursor.execute(f"PRAGMA synchronous={synchronous}")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=5000")
    cursor.close()
