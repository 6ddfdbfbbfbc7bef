"""Sessions: the event log of one conversation, the turns that extend it, and their manager.

- `session`: events, the `Session` folded from them, and `SessionError`;
- `acts`: a chat message read once as a `DialogueAct` with its slots (`reference` finds the
  objects named, relative places and values heard; `acts.toml` holds their words);
- `turns`: one request (a placement, a correction, an answer, a chat message) as a `Turn`,
  and what the robot says back (`wording`);
- `language`: the `Language` that pairs a domain's parser and phrasing for a session, within a
  turn's time budget (`budget`);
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
