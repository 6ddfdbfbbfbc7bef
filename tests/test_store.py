"""The event store on a real SQLite file: one writer taken in turn, conflicts, threads."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from dialogue.session import Event
from dialogue.store import EventStore, SequenceConflict, StoreError


def _event(seq: int, kind: str = "said") -> Event:
    return Event(seq, kind, {"n": seq}, {"kind": "explicit", "bars": []})


@pytest.fixture
def store(tmp_path):
    s = EventStore(f"sqlite:///{tmp_path / 's.db'}")
    s.create("s1", "alice", "dishwasher", [_event(1, "created")])
    yield s
    s.close()


def test_a_conflict_writes_nothing_and_the_writer_goes_on(store):
    with pytest.raises(SequenceConflict, match="at event 1, not 5"):
        store.append("s1", [_event(6)], after_seq=5)
    # The same connection serves the next write: the failed transaction was rolled back.
    store.append("s1", [_event(2)], after_seq=1, idem=("k", "h", 200, "{}"))
    assert [e.seq for e in store.events("s1")] == [1, 2]
    assert store.stored_response("k") is not None
    with pytest.raises(SequenceConflict):
        store.append("s1", [_event(2)], after_seq=1)
    assert [e.seq for e in store.events("s1")] == [1, 2]


def test_many_threads_appending_to_many_sessions_lose_nothing(store, tmp_path):
    for i in range(8):
        store.create(f"t{i}", None, "dishwasher", [_event(1, "created")])
    errors: list[BaseException] = []

    def writer(sid: str) -> None:
        try:
            for seq in range(2, 52):
                store.append(sid, [_event(seq)], after_seq=seq - 1)
        except BaseException as exc:  # reported below, not lost in the thread
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(f"t{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert errors == []
    for i in range(8):
        assert [e.seq for e in store.events(f"t{i}")] == list(range(1, 52))
    with sqlite3.connect(tmp_path / "s.db") as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert raw.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_a_write_after_close_reopens_the_writer(tmp_path):
    store = EventStore(f"sqlite:///{tmp_path / 'r.db'}")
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
