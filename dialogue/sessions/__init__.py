"""Sessions: the event log of one conversation, the turns that extend it, and their manager.

- `session`: events, the `Session` folded from them, and `SessionError`;
- `turns`: one request (a placement, a correction, an answer, a chat message) as a `Turn`;
- `language`: the `Language` that pairs a domain's parser and phrasing for a session;
- `manager`: the cache of live sessions over the event store, with per-session locks.
"""

from dialogue.sessions.language import Language
from dialogue.sessions.session import (
    Event,
    PendingQuestion,
    Session,
    SessionError,
    SessionSettings,
    creation_event,
)

__all__ = [
    "Event",
    "Language",
    "PendingQuestion",
    "Session",
    "SessionError",
    "SessionSettings",
    "creation_event",
]
