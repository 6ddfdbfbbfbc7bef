"""What scale-out costs per request in the store, on SQLite and on a throwaway PostgreSQL.

    python -m evals.bench_store [--repeat 2000]

- the check of a cached session against the database (`EventStore.head`: one indexed query),
  beside what holding no cache would cost instead: replaying the session's whole log, for
  sessions of 10, 40 and 120 events (the choice in dialogue/sessions/manager.py);
- catching a stale copy up by one event (the events after it, applied);
- the deployment-wide rate limit (`SharedRateLimiter.acquire`: one upsert), called directly
  and through a worker thread as the guard calls it.

PostgreSQL is started as the tests start it (tests/postgres.py: a Unix socket, fsync off), so
its figures are a lower bound for a server across a network.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import anyio

import inference as inf
from dialogue.sessions.session import Session, SessionSettings, creation_event
from dialogue.sessions.turns import begin, observe
from dialogue.store.sql import EventStore

ROOT = Path(__file__).resolve().parents[1]


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Median and p95 in microseconds."""
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        fn()
        times.append((time.perf_counter() - started) * 1e6)
    times.sort()
    return statistics.median(times), times[int(0.95 * (len(times) - 1))]


def stored_session(store: EventStore, n_events: int) -> str:
    """A session on a 40-object laundry domain with about `n_events` events (acceptances)."""
    from dialogue.service.settings import Settings  # noqa: F401  (the service's import cost)
    from dialogue.sessions.language import Language
    from evals.load_test import many_objects_domain

    domain = inf.parse_domain(many_objects_domain(80), source="bench")
    first = creation_event(domain, SessionSettings(policy="never"))
    sid = uuid.uuid4().hex
    session = Session.replay(sid, [first])
    first.belief = session.last_belief
    turn = begin(session)
    store.create(sid, None, domain.name, [first, *turn.events])
    session = turn.session
    language = Language(None)
    while session.seq < n_events and session.proposal is not None:
        turn = observe(session, "acceptance", session.proposal[0], None, language)
        store.append(sid, turn.events, session.seq)
        session = turn.session
    return sid


def bench(url: str, label: str, repeat: int) -> None:
    store = EventStore(url)
    try:
        sids = {n: stored_session(store, n) for n in (10, 40, 120)}
        med, p95 = timed(lambda: store.head(sids[40]), repeat)
        print(f"{label}: check a cached session (head): median {med:.0f} us, p95 {p95:.0f} us")
        for sid in sids.values():
            events = store.events(sid)

            def replay(sid: str = sid, events: list = events) -> None:  # type: ignore[type-arg]
                Session.replay(sid, store.events(sid))

            med, p95 = timed(replay, max(20, repeat // 20))
            print(
                f"{label}: no cache, read and replay {len(events)} events instead: "
                f"median {med / 1e3:.2f} ms, p95 {p95 / 1e3:.2f} ms"
            )
        sid = sids[40]
        log = store.events(sid)
        stale = Session.replay(sid, log[:-1])

        def catch_up() -> None:
            store.head(sid)
            copy = stale.copy()
            for event in store.events(sid, after=stale.seq):
                copy.apply(event)

        med, p95 = timed(catch_up, repeat // 4)
        print(f"{label}: catch a stale copy up by one event: median {med:.0f} us, p95 {p95:.0f} us")
    finally:
        store.close()


def bench_rate_limit(url: str, repeat: int) -> None:
    from dialogue.store.ratelimit import SharedRateLimiter

    limiter = SharedRateLimiter(url, rate=1e9, burst=10**9, fallback=lambda c: 0.0)
    try:
        med, p95 = timed(lambda: limiter.acquire("key:bench"), repeat)
        print(f"postgresql: shared rate limit, one upsert: median {med:.0f} us, p95 {p95:.0f} us")

        async def through_thread() -> tuple[float, float]:
            threads = anyio.CapacityLimiter(4)
            times = []
            for _ in range(repeat):
                started = time.perf_counter()
                await anyio.to_thread.run_sync(limiter.acquire, "key:bench", limiter=threads)
                times.append((time.perf_counter() - started) * 1e6)
            times.sort()
            return statistics.median(times), times[int(0.95 * (len(times) - 1))]

        med, p95 = asyncio.run(through_thread())
        print(
            f"postgresql: shared rate limit as the guard calls it (worker thread): "
            f"median {med:.0f} us, p95 {p95:.0f} us"
        )
    finally:
        limiter.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=2000)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bench(f"sqlite:///{tmp}/bench.db", "sqlite", args.repeat)
    sys.path.insert(0, str(ROOT))
    from tests import postgres as pg

    with pg.cluster() as template:
        url = pg.new_database(template)
        bench(url, "postgresql", args.repeat)
        bench_rate_limit(url, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
