"""Sessions built and driven in process, through the same turns as the service."""

from __future__ import annotations

from collections.abc import Mapping

import inference as inf
from dialogue.sessions import turns
from dialogue.sessions.language import Language
from dialogue.sessions.session import Session, SessionSettings, creation_event

GROUNDING = Language(None)


def new_session(
    domain_name: str = "dishwasher", policy: str = "never", order: tuple[str, ...] | None = None
) -> Session:
    domain = inf.load_domain(domain_name)
    first = creation_event(domain, SessionSettings(policy=policy), order)
    return turns.begin(Session.replay("ab" * 16, [first])).session


def placed(session: Session, where: Mapping[str, str]) -> Session:
    """`session` after the person put each proposed object where `where` says (in order)."""
    for obj, loc in where.items():
        if session.proposal is None or session.proposal[0] != obj:
            raise ValueError(f"{obj!r} is not the proposal {session.proposal!r}")
        kind = "acceptance" if session.proposal[1] == loc else "correction"
        session = turns.observe(session, kind, obj, loc, GROUNDING).session
        if session.pending is not None:
            raise ValueError("a question is pending; use policy 'never'")
    return session


def with_question(
    question: inf.Question, domain_name: str = "dishwasher", policy: str = "never"
) -> Session:
    """A session whose pending question is `question` (asked as the template words it)."""
    session = new_session(domain_name, policy).copy()
    from dialogue.phrasing import template_text
    from dialogue.sessions.session import new_event, question_to_json

    text = template_text(question, session.domain)
    new_event(
        session,
        "asked",
        {"question": question_to_json(question), "text": text, "path": "template", "gain": 0.0},
    )
    return session
