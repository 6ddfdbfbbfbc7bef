"""The SQL event store (SQLite or PostgreSQL): append-only session logs and idempotency records."""

from dialogue.store.sql import (
    DuplicateRequest,
    EventStore,
    SequenceConflict,
    SessionGone,
    SessionHead,
    SessionRow,
    StoredResponse,
    StoreError,
)

__all__ = [
    "DuplicateRequest",
    "EventStore",
    "SequenceConflict",
    "SessionGone",
    "SessionHead",
    "SessionRow",
    "StoreError",
    "StoredResponse",
]
