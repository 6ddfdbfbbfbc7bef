"""What the robot does with each message: the decisions of the loop, producing events and replies.

Every handler works on a copy of the session, applies the events it creates as it goes, and
returns them with the robot's replies. The caller stores the events in one transaction and only
then swaps the copy in, so a failed request changes nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import inference as inf
from dialogue.parsing import AskConfirm, AskLocation, ParseContext, asked_for, to_answer
from dialogue.phrasing import place_phrase, places_list, reask_text
from dialogue.sessions.language import Language
from dialogue.sessions.session import (
    ConflictError,
    Event,
    NotFoundError,
    Session,
    SessionError,
    answer_to_json,
    new_event,
    question_to_json,
)

ReplyKind = Literal["proposal", "question", "reask", "ack", "done", "info"]


@dataclass(frozen=True, slots=True)
class Reply:
    kind: ReplyKind
    text: str
    question_seq: int | None = None
    proposal: tuple[str, str] | None = None


@dataclass(slots=True)
class Turn:
    session: Session
    events: list[Event] = field(default_factory=list)
    replies: list[Reply] = field(default_factory=list)

    def emit(self, type_: Any, payload: dict[str, Any]) -> Event:
        event = new_event(self.session, type_, payload)
        self.events.append(event)
        return event


def begin(session: Session) -> Turn:
    """The first proposal of a new session."""
    turn = Turn(session.copy())
    _propose_next(turn)
    return turn


# ---------------------------------------------------------------- feedback on a placement


def observe(
    session: Session,
    kind: str,
    obj: str,
    location: str | None,
    language: Language,
    text: str | None = None,
) -> Turn:
    """A structured acceptance or correction of `obj` (the proposal, or an object placed before)."""
    turn = Turn(session.copy())
    _feedback(turn, kind, obj, location, text)
    _after_feedback(turn, language)
    return turn


def observe_state(session: Session, placements: Mapping[str, str], language: Language) -> Turn:
    """A full placement state: every object whose location differs is a correction; the
    proposed object, if left where the robot put it, is accepted."""
    s = session
    turn = Turn(s.copy())
    for obj, loc in placements.items():
        require_object(s, obj)
        inf.answers.location_index(s.domain, loc)
        if obj not in s.placements and (s.proposal is None or s.proposal[0] != obj):
            raise SessionError(f"{obj!r} has not been placed or proposed yet")
    if s.pending is not None:
        raise ConflictError("a question is pending; answer it before posting placements")
    for obj, loc in placements.items():
        current = s.placements.get(obj)
        if current is not None and current != loc:
            _feedback(turn, "correction", obj, loc, None)
    if s.proposal is not None and s.proposal[0] in placements:
        obj = s.proposal[0]
        loc = placements[obj]
        _feedback(turn, "acceptance" if loc == s.proposal[1] else "correction", obj, loc, None)
        _after_feedback(turn, language)
    return turn


def require_object(session: Session, obj: str) -> None:
    """Unknown objects are a 404 (the resource does not exist), not a 422."""
    try:
        session.domain.object(obj)
    except KeyError:
        raise NotFoundError(f"no object {obj!r} in this session's domain") from None


def _feedback(turn: Turn, kind: str, obj: str, location: str | None, text: str | None) -> None:
    s = turn.session
    require_object(s, obj)
    if s.pending is not None:
        raise ConflictError("a question is pending; answer it before giving feedback")
    if s.proposal is not None and s.proposal[0] == obj:
        robot = s.proposal[1]
    elif obj in s.placements:
        robot = s.placements[obj]
    else:
        raise SessionError(f"{obj!r} has not been placed or proposed yet")
    if kind == "acceptance":
        if location is not None and location != robot:
            raise SessionError(f"acceptance of {obj!r} at {location!r}, but it is at {robot!r}")
        turn.emit("accepted", {"object": obj, "location": robot, "text": text})
        return
    if kind != "correction" or location is None:
        raise SessionError("an observation is an acceptance or a correction with a location")
    inf.answers.location_index(s.domain, location)
    if location == robot:
        turn.emit("accepted", {"object": obj, "location": robot, "text": text})
        return
    turn.emit("corrected", {"object": obj, "robot": robot, "human": location, "text": text})


def _after_feedback(turn: Turn, language: Language) -> None:
    s = turn.session
    last = turn.events[-1] if turn.events else None
    if last is None or last.type not in ("accepted", "corrected"):
        return
    obj = last.payload["object"]
    moment: inf.policy.Moment = "correction" if last.type == "corrected" else "acceptance"
    if last.type == "corrected":
        where = place_phrase(s.domain, last.payload["human"])
        turn.replies.append(Reply("ack", f"Got it: the {obj} goes {where}."))
    else:
        turn.replies.append(Reply("ack", f"Great, the {obj} stays there."))
    policy = s.settings.make_policy()
    question = None
    if policy.considers(s.belief, moment):
        ranked = s.ranked_questions(obj, after_feedback=True)
        question = policy.choose(s.belief, ranked, moment, s.rng())
    if question is None:
        _propose_next(turn)
        return
    gain = next(q.gain for q in ranked if q.question == question)
    phrased = language.phrase(question, s.domain, seed=s.seq)
    event = turn.emit(
        "asked",
        {
            "question": question_to_json(question),
            "text": phrased.text,
            "path": phrased.path,
            "reason": phrased.reason,
            "gain": gain,
        },
    )
    turn.replies.append(Reply("question", phrased.text, question_seq=event.seq))


def _propose_next(turn: Turn) -> None:
    s = turn.session
    obj = s.next_object
    if obj is None:
        turn.replies.append(Reply("done", "All objects are placed. Thank you!"))
        return
    location = s.belief.best_location(obj)
    # The wording is stored with the event, so a resumed session shows what was said.
    text = f"I'll put the {obj} {place_phrase(s.domain, location)}. Is that right?"
    turn.emit("proposed", {"object": obj, "location": location, "text": text})
    turn.replies.append(Reply("proposal", text, proposal=(obj, location)))


# ---------------------------------------------------------------- answers


def answer_structured(session: Session, value: inf.AnswerValue | None, language: Language) -> Turn:
    turn = Turn(session.copy())
    pending = _pending(turn.session)
    try:
        answer = inf.Answer(pending.question, value)
        # resolves location ids and answer values against the domain
        inf.answers.answer_likelihood(
            turn.session.domain, answer, turn.session.settings.user_model()
        )
    except inf.InferenceError as exc:
        raise SessionError(str(exc)) from exc
    turn.emit(
        "answered",
        {
            "question_seq": pending.seq,
            "text": None,
            "structured": inf.codec.answer_value_to_json(value),
            "parse": None,
            "evidence": answer_to_json(answer),
            "unclear": False,
        },
    )
    turn.replies.append(Reply("ack", "Thanks, that helps."))
    _propose_next(turn)
    return turn


def answer_text(session: Session, text: str, language: Language) -> Turn:
    turn = Turn(session.copy())
    s = turn.session
    pending = _pending(s)
    obj = s.domain.object(pending.question.object)
    asked = asked_for(pending.question, s.domain, pending.text)
    parsed = language.parse(text, asked, ParseContext.from_domain(s.domain, obj))
    parse_json = {
        "value": inf.codec.answer_value_to_json(parsed.value),
        "probabilities": [[inf.codec.answer_value_to_json(v), p] for v, p in parsed.probabilities],
    }
    if parsed.unclear:
        reask = pending.reasks < s.settings.max_reasks
        turn.emit(
            "answered",
            {
                "question_seq": pending.seq,
                "text": text,
                "parse": parse_json,
                "evidence": {"value": None},
                "unclear": True,
                "reask": reask,
            },
        )
        if reask:
            turn.replies.append(
                Reply("reask", reask_text(pending.question, s.domain), question_seq=pending.seq)
            )
        else:
            turn.replies.append(Reply("info", "Let's move on; I'll learn from what you do."))
            _propose_next(turn)
        return turn
    answer = to_answer(parsed, pending.question)
    turn.emit(
        "answered",
        {
            "question_seq": pending.seq,
            "text": text,
            "parse": parse_json,
            "evidence": answer_to_json(answer),
            "unclear": False,
        },
    )
    turn.replies.append(Reply("ack", "Thanks, that helps."))
    _propose_next(turn)
    return turn


def _pending(session: Session) -> Any:
    if session.pending is None:
        raise ConflictError("no question is pending")
    return session.pending


# ---------------------------------------------------------------- free-text chat


def chat(session: Session, text: str, language: Language) -> Turn:
    """A chat message: an answer while a question is pending, else feedback on the proposal."""
    if session.pending is not None:
        return answer_text(session, text, language)
    if session.proposal is None:
        turn = Turn(session.copy())
        turn.replies.append(Reply("done", "All objects are placed. Thank you!"))
        return turn
    obj, robot = session.proposal
    s = session
    context = ParseContext.from_domain(s.domain, s.domain.object(obj))
    locations = tuple((loc.id, loc.label) for loc in s.domain.locations)
    where = language.parse(text, AskLocation(locations), context)
    if where.value is not None:
        kind = "acceptance" if where.value == robot else "correction"
        return observe(s, kind, obj, str(where.value), language, text=text)
    if not session.awaiting_location:
        label = s.domain.location(robot).label
        verdict = language.parse(text, AskConfirm(f"Is the {obj} right on the {label}?"), context)
        if verdict.value == "yes":
            return observe(s, "acceptance", obj, robot, language, text=text)
        if verdict.value == "no":
            turn = Turn(s.copy())
            turn.emit("said", {"text": text, "meaning": "rejected", "awaiting_location": True})
            turn.replies.append(Reply("question", f"Where should the {obj} go instead?"))
            return turn
    turn = Turn(s.copy())
    turn.emit(
        "said", {"text": text, "meaning": "unclear", "awaiting_location": session.awaiting_location}
    )
    turn.replies.append(
        Reply(
            "reask",
            f"Sorry, I didn't catch that. Should the {obj} stay {place_phrase(s.domain, robot)}, "
            f"or go somewhere else ({places_list(s.domain)})?",
        )
    )
    return turn
