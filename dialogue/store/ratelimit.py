"""A rate limit shared by every server process on one PostgreSQL database.

One token bucket per client, kept in a row of an UNLOGGED table (no write-ahead log: a crash of
the database forgets the buckets, which only refills them) and updated by one upsert per
request, on the database's clock so that machines with skewed clocks share one bucket
correctly. The upsert locks the client's row for the length of one statement, so two processes
never both spend the last token. What it costs per request is measured by
`python -m evals.bench_store`.

If the database cannot be reached, the limit falls back to this process's own buckets (and
says so in the log) rather than refusing every request.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from sqlalchemy import create_engine, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import SQLAlchemyError

from dialogue.store.sql import StoreError, schema_lock

log = logging.getLogger("clarify.store")

TABLE = "clarify_rate_buckets"

_CREATE = f"""
CREATE UNLOGGED TABLE IF NOT EXISTS {TABLE} (
    client varchar(300) PRIMARY KEY,
    tokens double precision NOT NULL,
    updated double precision NOT NULL,
    granted boolean NOT NULL
)"""

# The bucket refills at :rate tokens a second up to :burst; a request takes one token if there
# is one. `granted` says whether this request took it (RETURNING sees only the new row).
_TAKE = text(
    f"""
INSERT INTO {TABLE} AS b (client, tokens, updated, granted)
VALUES (:client, :burst - 1, extract(epoch from clock_timestamp()), true)
ON CONFLICT (client) DO UPDATE SET
    tokens = LEAST(:burst, b.tokens + GREATEST(0, EXCLUDED.updated - b.updated) * :rate)
        - CASE WHEN LEAST(:burst, b.tokens + GREATEST(0, EXCLUDED.updated - b.updated) * :rate)
                    >= 1 THEN 1 ELSE 0 END,
    updated = EXCLUDED.updated,
    granted = LEAST(:burst, b.tokens + GREATEST(0, EXCLUDED.updated - b.updated) * :rate) >= 1
RETURNING granted, tokens
"""
)

# Buckets idle this long are full again whatever their state: dropping them changes nothing.
_PRUNE = text(f"DELETE FROM {TABLE} WHERE updated < extract(epoch from clock_timestamp()) - :idle")
_PRUNE_EVERY = 10_000


class SharedRateLimiter:
    """`acquire(client)` is 0.0 when the request may go ahead, else the seconds to wait; it
    blocks for one round trip to the database (call it off the event loop)."""

    def __init__(
        self,
        url: str,
        rate: float,
        burst: int,
        fallback: Callable[[str], float],
        *,
        connections: int = 2,
    ) -> None:
        if rate <= 0 or burst < 1:
            raise StoreError(f"rate limit needs rate > 0 and burst >= 1, got {rate}, {burst}")
        if make_url(url).get_backend_name() != "postgresql":
            raise StoreError("a rate limit shared through the database needs PostgreSQL")
        self.rate = rate
        self.burst = burst
        self._fallback = fallback
        # Its own few connections: a request waiting for a pooled connection of the store
        # must not also hold up every other caller's rate check.
        self.engine: Engine = create_engine(
            url, pool_size=connections, max_overflow=0, pool_timeout=5, pool_pre_ping=True
        )
        self._calls = 0
        self._lock = threading.Lock()
        self._warned_at = 0.0
        try:
            with self.engine.begin() as conn:
                schema_lock(conn)  # CREATE ... IF NOT EXISTS races between processes
                conn.exec_driver_sql(_CREATE)
        except SQLAlchemyError as exc:
            name = exc.__class__.__name__
            raise StoreError(f"cannot create the rate-limit table: {name}") from exc

    def acquire(self, client: str) -> float:
        with self._lock:
            self._calls += 1
            prune = self._calls % _PRUNE_EVERY == 0
        params = {"client": client, "rate": self.rate, "burst": float(self.burst)}
        try:
            with self.engine.connect() as conn:
                granted, tokens = conn.execute(_TAKE, params).one()
                if prune:
                    conn.execute(_PRUNE, {"idle": 2 * self.burst / self.rate + 60})
                conn.commit()
        except SQLAlchemyError as exc:
            now = time.monotonic()
            if now - self._warned_at > 60:
                self._warned_at = now
                log.warning(
                    "the shared rate limit is unreachable (%s): counting per process",
                    exc.__class__.__name__,
                )
            return self._fallback(client)
        return 0.0 if granted else (1.0 - float(tokens)) / self.rate

    def close(self) -> None:
        self.engine.dispose()
