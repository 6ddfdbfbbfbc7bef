"""The event store on real databases: a SQLite file (one writer taken in turn) and, where the
PostgreSQL server binaries are installed, a throwaway local PostgreSQL cluster."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dialogue.sessions.session import Event
from dialogue.store.sql import EventStore, SequenceConflict, StoreError
from tests import postgres as pg


def _event(seq: int, kind: str = "said") -> Event:
    return Event(seq, kind, {"n": seq}, {"kind": "explicit", "bars": []})


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A throwaway PostgreSQL cluster (tests/postgres.py); yields a URL template with `{db}`."""
    try:
        with pg.cluster() as template:
            yield template
    except pg.Unavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 's.db'}"
    return pg.new_database(request.getfixturevalue("postgres"))


@pytest.fixture
def store(url: str) -> Iterator[EventStore]:
    s = EventStore(url)
    s.create("s1", "alice", "dishwasher", [_event(1, "created")])
    yield s
    s.close()


def test_a_conflict_writes_nothing_and_the_writer_goes_on(store):
    with pytest.raises(SequenceConflict, match="at event 1, not 5"):
        store.append("s1", [_event(6)], after_seq=5)
    store.append("s1", [_event(2)], after_seq=1, idem=("k", "h", 200, "{}"))
    assert [e.seq for e in store.events("s1")] == [1, 2]
    stored = store.stored_response("k")
    assert stored is not None and (stored.request_hash, stored.status) == ("h", 200)
    with pytest.raises(SequenceConflict):
        store.append("s1", [_event(2)], after_seq=1)
    assert [e.seq for e in store.events("s1")] == [1, 2]


def test_sessions_are_listed_per_owner_and_deleted(store):
    store.create("s2", "bob", "pantry", [_event(1, "created"), _event(2)])
    assert [r.id for r in store.list_sessions("alice", all_owners=False)] == ["s1"]
    assert {r.id for r in store.list_sessions(None, all_owners=True)} == {"s1", "s2"}
    row = store.session("s2")
    assert row is not None and (row.owner, row.domain, row.event_count) == ("bob", "pantry", 2)
    assert store.delete("s2") is True
    assert store.delete("s2") is False
    assert store.session("s2") is None
    assert store.ping() is True


def test_many_threads_appending_to_many_sessions_lose_nothing(store):
    for i in range(8):
        store.create(f"t{i}", None, "dishwasher", [_event(1, "created")])
    errors: list[BaseException] = []

    def writer(sid: str) -> None:
        try:
            for seq in range(2, 42):
                store.append(sid, [_event(seq)], after_seq=seq - 1)
        except BaseException as exc:  # reported below, not lost in the thread
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(f"t{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert errors == []
    for i in range(8):
        assert [e.seq for e in store.events(f"t{i}")] == list(range(1, 42))


def test_two_writers_racing_on_one_session_one_wins(store):
    """Two stores (as two server processes would) append the same next event: exactly one
    commits, the other gets SequenceConflict and nothing of it is written."""
    other = EventStore(store.url)
    try:
        results: list[str] = []
        barrier = threading.Barrier(2)

        def write(s: EventStore, tag: str) -> None:
            barrier.wait()
            try:
                s.append("s1", [Event(2, "said", {"by": tag})], after_seq=1)
                results.append("ok")
            except SequenceConflict:
                results.append("conflict")

        threads = [
            threading.Thread(target=write, args=(store, "a")),
            threading.Thread(target=write, args=(other, "b")),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert sorted(results) == ["conflict", "ok"]
        assert [e.seq for e in store.events("s1")] == [1, 2]
    finally:
        other.close()


def test_the_service_replays_a_session_kept_in_postgresql(url):
    """Through the whole service: turns stored in one app are replayed by a fresh one."""
    from fastapi.testclient import TestClient

    from dialogue.service.app import create_app
    from dialogue.service.settings import Settings
    from dialogue.sessions.language import Language

    def app():  # type: ignore[no-untyped-def]
        return create_app(Settings(database_url=url, load_model=False), language=Language(None))

    with TestClient(app(), base_url="http://127.0.0.1") as client:
        sid = client.post("/v1/sessions", json={"domain": "dishwasher"}).json()["session"]["id"]
        proposal = client.get(f"/v1/sessions/{sid}/proposal").json()
        body = {"kind": "correction", "object": proposal["object"], "location": "Q4"}
        if proposal["location"] == "Q4":
            body["location"] = "Q1"
        r = client.post(f"/v1/sessions/{sid}/observations", json=body)
        assert r.status_code == 200
        before = client.get(f"/v1/sessions/{sid}/belief").json()
        events = client.get(f"/v1/sessions/{sid}/events").json()
    with TestClient(app(), base_url="http://127.0.0.1") as client:
        assert client.get(f"/v1/sessions/{sid}/belief").json() == before
        assert client.get(f"/v1/sessions/{sid}/events").json() == events


def test_sqlite_file_is_in_wal_mode_and_intact(tmp_path):
    store = EventStore(f"sqlite:///{tmp_path / 'w.db'}")
    store.create("a", None, "d", [_event(1, "created")])
    store.append("a", [_event(2)], after_seq=1)
    store.close()
    with sqlite3.connect(tmp_path / "w.db") as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert raw.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_a_write_after_close_reopens_the_writer(url):
    store = EventStore(url)
    store.create("a", None, "d", [_event(1, "created")])
    store.close()
    store.append("a", [_event(2)], after_seq=1)
    assert [e.seq for e in store.events("a")] == [1, 2]
    store.close()


def test_bad_settings_are_named():
    with pytest.raises(StoreError, match="synchronous must be NORMAL, FULL or EXTRA, got 'OFF'"):
        EventStore("sqlite:///x.db", sqlite_synchronous="off")
    with pytest.raises(StoreError, match="cannot open database"):
        EventStore("nosuchdialect://x")


def test_a_refused_value_is_a_short_error_without_sql(url):
    """A value the database refuses (PostgreSQL: a NUL byte, a name over its column) is an
    error that names no SQL, no bound values and no driver text, and that says it cannot
    succeed (not a retryable StoreError)."""
    from dialogue.store.sql import RejectedValueError

    store = EventStore(url)
    try:
        for domain in ["dish\x00washer", "d" * 250]:
            try:
                store.create(f"s{len(domain)}", "alice-key", domain, [_event(1, "created")])
            except RejectedValueError as exc:
                text = str(exc)
                assert "INSERT" not in text and "alice-key" not in text and "psycopg" not in text
                assert len(text) < 100
            else:  # SQLite stores both as they are
                assert url.startswith("sqlite")
    finally:
        store.close()


def test_the_service_answers_such_names_with_a_422_before_the_database(url):
    from fastapi.testclient import TestClient

    import inference as inf
    from dialogue.service.app import create_app
    from dialogue.service.settings import Settings
    from dialogue.sessions.language import Language

    app = create_app(Settings(database_url=url, load_model=False), language=Language(None))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        for name in ["dish\x00washer", "d" * 250]:
            inline = inf.domain_to_json(inf.load_domain("dishwasher"))
            inline["name"] = name
            r = client.post("/v1/sessions", json={"domain": inline})
            assert r.status_code == 422, r.text
            assert "INSERT" not in r.text and "Retry-After" not in r.headers
            r = client.post("/v1/sessions", json={"domain": name})
            assert r.status_code == 422, r.text


# ---------------------------------------------------------------- many processes on one database


def test_head_is_the_live_sessions_owner_and_last_event(store):
    from dialogue.store.sql import SessionHead

    assert store.head("s1") == SessionHead("alice", 1)
    store.append("s1", [_event(2), _event(3)], after_seq=1)
    assert store.head("s1") == SessionHead("alice", 3)
    assert [e.seq for e in store.events("s1", after=1)] == [2, 3]
    assert store.head("nope") is None
    store.delete("s1")
    assert store.head("s1") is None


def test_an_append_to_a_deleted_session_writes_nothing(store):
    from dialogue.store.sql import SessionGone

    other = EventStore(store.url)  # another process
    try:
        assert other.delete("s1") is True
        with pytest.raises(SessionGone):
            store.append("s1", [_event(2)], after_seq=1)
        with pytest.raises(SessionGone):
            store.append("never", [_event(2)], after_seq=1)
        assert [e.seq for e in store.events("s1")] == [1]
    finally:
        other.close()


def test_racing_deletes_and_appends_leave_no_event_after_the_delete(store):
    """Appends from one store race a delete from another: no append that began after the
    delete returned succeeds, and every append that succeeded is in the log."""
    from dialogue.store.sql import SessionGone

    other = EventStore(store.url)
    try:
        done: list[int] = []
        late: list[int] = []
        deleted = threading.Event()

        def appender() -> None:
            seq = 1
            while True:
                began_after_delete = deleted.is_set()
                try:
                    store.append("s1", [_event(seq + 1)], after_seq=seq)
                except SessionGone:
                    return
                seq += 1
                done.append(seq)
                if began_after_delete:
                    late.append(seq)

        thread = threading.Thread(target=appender)
        thread.start()
        while len(done) < 20 and thread.is_alive():
            time.sleep(0.001)
        assert other.delete("s1") is True
        deleted.set()
        thread.join(timeout=30)
        assert not thread.is_alive() and late == []
        assert [e.seq for e in store.events("s1")] == list(range(1, done[-1] + 1))
    finally:
        other.close()


def test_the_same_idempotency_key_from_two_processes_is_stored_once(store):
    """Two stores create a session under one idempotency key at once: one commits, the other
    gets DuplicateRequest carrying the winner's stored response, and only one session exists."""
    from dialogue.store.sql import DuplicateRequest

    other = EventStore(store.url)
    try:
        barrier = threading.Barrier(2)
        outcomes: list[object] = []

        def create(s: EventStore, sid: str) -> None:
            barrier.wait()
            try:
                s.create(sid, "alice", "d", [_event(1, "created")], ("k", "h", 201, sid))
                outcomes.append("ok")
            except DuplicateRequest as exc:
                outcomes.append(exc)

        threads = [
            threading.Thread(target=create, args=(store, "a1")),
            threading.Thread(target=create, args=(other, "b1")),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert outcomes.count("ok") == 1
        (dup,) = [o for o in outcomes if isinstance(o, DuplicateRequest)]
        assert dup.stored is not None and dup.stored.status == 201
        winner = dup.stored.body
        assert {r.id for r in store.list_sessions(None, all_owners=True)} == {"s1", winner}
        assert "k" not in str(dup) and "INSERT" not in str(dup)
    finally:
        other.close()


def test_the_shared_rate_limit_holds_across_processes(postgres):
    """Two limiters (two processes) on one database share each client's bucket."""
    from dialogue.store.ratelimit import SharedRateLimiter

    url = pg.new_database(postgres)

    def never(client: str) -> float:
        raise AssertionError("the database is up: no fallback")

    a = SharedRateLimiter(url, rate=0.001, burst=10, fallback=never)
    b = SharedRateLimiter(url, rate=0.001, burst=10, fallback=never)
    try:
        waits = [(a if i % 2 else b).acquire("key:robot") for i in range(30)]
        assert sum(w == 0.0 for w in waits) == 10  # the burst, once, not once per process
        assert all(w > 0 for w in waits[10:])
        assert a.acquire("key:other") == 0.0  # another client has its own bucket
    finally:
        a.close()
        b.close()


def test_the_shared_rate_limit_falls_back_to_the_process_when_the_database_is_gone(postgres):
    from sqlalchemy import create_engine

    from dialogue.store.ratelimit import SharedRateLimiter

    url = pg.new_database(postgres)
    calls: list[str] = []
    limiter = SharedRateLimiter(url, rate=1.0, burst=1, fallback=lambda c: calls.append(c) or 0.0)
    limiter.engine.dispose()
    # the same database, on a port nothing listens on: as if the server had gone away
    limiter.engine = create_engine(url.replace("port=", "port=1"))
    try:
        assert limiter.acquire("key:robot") == 0.0
        assert calls == ["key:robot"]
    finally:
        limiter.close()


def test_the_shared_rate_limit_refuses_sqlite(tmp_path):
    from dialogue.store.ratelimit import SharedRateLimiter

    with pytest.raises(StoreError, match="needs PostgreSQL"):
        SharedRateLimiter(f"sqlite:///{tmp_path / 'r.db'}", 1.0, 1, fallback=lambda c: 0.0)
