"""The SQL event store (SQLite or PostgreSQL): append-only session logs and idempotency records."""

from dialogue.store.sql import EventStore, SequenceConflict, SessionRow, StoredResponse, StoreError

__all__ = ["EventStore", "SequenceConflict", "SessionRow", "StoreError", "StoredResponse"]
