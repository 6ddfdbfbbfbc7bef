"""The event store on real databases: a SQLite file (one writer taken in turn) and, where the
PostgreSQL server binaries are installed, a throwaway local PostgreSQL cluster."""

from __future__ import annotations

import itertools
import os
import pwd
import shutil
import sqlite3
import subprocess
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from dialogue.sessions.session import Event
from dialogue.store.sql import EventStore, SequenceConflict, StoreError
from tests.server_process import free_port


def _event(seq: int, kind: str = "said") -> Event:
    return Event(seq, kind, {"n": seq}, {"kind": "explicit", "bars": []})


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A PostgreSQL cluster in a temporary directory, on a Unix socket only; yields a URL
    template with `{db}` for the database name."""
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if initdb is None or pg_ctl is None:
        pytest.skip("the PostgreSQL server binaries (initdb, pg_ctl) are not installed")
    # Not under pytest's tmp_path: that is private to root, and initdb must not run as root.
    root = Path(tempfile.mkdtemp(prefix="clarify-pg-"))
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    run_as: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no 'postgres' user to run initdb as")
        run_as = ["runuser", "-u", "postgres", "--"]
        shutil.chown(root, "postgres")
        shutil.chown(sock, "postgres")
    port = free_port()

    def run(*args: str) -> None:
        subprocess.run([*run_as, *args], check=True, capture_output=True, timeout=120)

    run(initdb, "-D", str(data), "-A", "trust", "-U", "clarify", "--no-sync")
    options = f"-k {sock} -c listen_addresses='' -p {port} -c fsync=off"
    run(pg_ctl, "-D", str(data), "-o", options, "-l", str(root / "log"), "-w", "start")
    try:
        yield f"postgresql+psycopg://clarify@/{{db}}?host={sock}&port={port}"
    finally:
        run(pg_ctl, "-D", str(data), "-m", "immediate", "stop")
        shutil.rmtree(root, ignore_errors=True)


_names = itertools.count()


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 's.db'}"
    template: str = request.getfixturevalue("postgres")
    import psycopg

    name = f"t{next(_names)}"
    admin = template.format(db="postgres").replace("postgresql+psycopg", "postgresql")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f"CREATE DATABASE {name}")
    return template.format(db=name)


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
