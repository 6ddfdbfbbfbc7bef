"""What the robot does with each message: the decisions of the loop, producing events and replies.

Every handler works on a copy of the session, applies the events it creates as it goes, and
returns them with the robot's replies. The caller stores the events in one transaction and only
then swaps the copy in, so a failed request changes nothing.

A chat message is read once into a `DialogueAct` (`acts.read_message`) and then acted on once
(`_act`); the events it creates record the act, its slots and how it was read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import inference as inf
from dialogue.parsing import ParsedAnswer, to_answer
from dialogue.phrasing import place_phrase, places_list, reask_text
from dialogue.sessions.acts import DialogueAct, candidate_json, read_message
from dialogue.sessions.budget import TurnBudget
from dialogue.sessions.language import Language
from dialogue.sessions.session import (
    ConflictError,
    Event,
    NotFoundError,
    PendingQuestion,
    Session,
    SessionError,
    answer_to_json,
    new_event,
    question_to_json,
)
from dialogue.sessions.wording import heard, is_plural, understood, which_object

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
    budget: TurnBudget | None = None,
) -> Turn:
    """A structured acceptance or correction of `obj` (the proposal, or an object placed before)."""
    turn = Turn(session.copy())
    _feedback(turn, kind, obj, location, text)
    _after_feedback(turn, language, budget or language.budget())
    return turn


def observe_state(
    session: Session,
    placements: Mapping[str, str],
    language: Language,
    budget: TurnBudget | None = None,
) -> Turn:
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
        _after_feedback(turn, language, budget or language.budget())
    return turn


def require_object(session: Session, obj: str) -> None:
    """Unknown objects are a 404 (the resource does not exist), not a 422."""
    try:
        session.domain.object(obj)
    except KeyError:
        raise NotFoundError(f"no object {obj!r} in this session's domain") from None


def _feedback(
    turn: Turn,
    kind: str,
    obj: str,
    location: str | None,
    text: str | None,
    act: dict[str, Any] | None = None,
) -> None:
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
    extra = {"act": act} if act is not None else {}
    if kind == "acceptance":
        if location is not None and location != robot:
            raise SessionError(f"acceptance of {obj!r} at {location!r}, but it is at {robot!r}")
        turn.emit("accepted", {"object": obj, "location": robot, "text": text, **extra})
        return
    if kind != "correction" or location is None:
        raise SessionError("an observation is an acceptance or a correction with a location")
    inf.answers.location_index(s.domain, location)
    if location == robot:
        turn.emit("accepted", {"object": obj, "location": robot, "text": text, **extra})
        return
    turn.emit(
        "corrected", {"object": obj, "robot": robot, "human": location, "text": text, **extra}
    )


def _after_feedback(turn: Turn, language: Language, budget: TurnBudget) -> None:
    s = turn.session
    last = turn.events[-1] if turn.events else None
    if last is None or last.type not in ("accepted", "corrected"):
        return
    obj = last.payload["object"]
    moment: inf.policy.Moment = "correction" if last.type == "corrected" else "acceptance"
    if last.type == "corrected":
        verb = "go" if is_plural(obj) else "goes"
        where = place_phrase(s.domain, last.payload["human"])
        turn.replies.append(Reply("ack", f"Got it: the {obj} {verb} {where}."))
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
    phrased = language.phrase(question, s.domain, seed=s.seq, budget=budget)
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


def answer_structured(
    session: Session,
    value: inf.AnswerValue | None,
    language: Language,
    budget: TurnBudget | None = None,
) -> Turn:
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
    turn.replies.append(Reply("ack", understood(pending.question, value, turn.session.domain)))
    _propose_next(turn)
    return turn


def answer_text(
    session: Session, text: str, language: Language, budget: TurnBudget | None = None
) -> Turn:
    """Free text while a question is pending (409 otherwise): read and acted on as in `chat`."""
    _pending(session)
    return chat(session, text, language, budget)


def _pending(session: Session) -> PendingQuestion:
    if session.pending is None:
        raise ConflictError("no question is pending")
    return session.pending


# ---------------------------------------------------------------- free-text chat


def chat(session: Session, text: str, language: Language, budget: TurnBudget | None = None) -> Turn:
    """A chat message: read once as a dialogue act, then acted on."""
    budget = budget or language.budget()
    if session.pending is None and session.proposal is None:
        turn = Turn(session.copy())
        turn.replies.append(Reply("done", "All objects are placed. Thank you!"))
        return turn
    act = read_message(session, text, language, budget)
    turn = Turn(session.copy())
    if turn.session.pending is not None:
        _act_on_question(turn, turn.session.pending, act, language, budget)
    else:
        _act_on_proposal(turn, act, language, budget)
    return turn


def _act_on_question(
    turn: Turn, pending: PendingQuestion, act: DialogueAct, language: Language, budget: TurnBudget
) -> None:
    s = turn.session
    trace = act.trace()
    if act.kind == "correction":
        if act.object is None or act.location is None:
            _ask_which_or_where(turn, act, trace)
            return
        # The person moved on to another object: the question ends without evidence.
        _answered(turn, pending, act.text, None, {"value": None}, trace, unclear=True)
        _feedback(turn, "correction", act.object, act.location, act.text, trace)
        _after_feedback(turn, language, budget)
        return
    if act.kind == "unsure":
        _answered(turn, pending, act.text, act.answer, {"value": None}, trace, unsure=True)
        turn.replies.append(Reply("ack", understood(pending.question, None, s.domain)))
        _propose_next(turn)
        return
    if act.kind == "question":
        turn.emit("said", {"text": act.text, "meaning": "question", "act": trace})
        why = f"I'm asking so I can tell where things like the {pending.question.object} go. "
        text = (why if act.why else "") + pending.text
        turn.replies.append(Reply("reask", text, question_seq=pending.seq))
        return
    if act.kind == "answer" and act.answer is not None and act.heard is None:
        answer = to_answer(act.answer, pending.question)
        _answered(turn, pending, act.text, act.answer, answer_to_json(answer), trace)
        turn.replies.append(Reply("ack", understood(pending.question, answer.value, s.domain)))
        _propose_next(turn)
        return
    # Unclear: nothing read, or a value the object does not have. Asked again a few times.
    reask = pending.reasks < s.settings.max_reasks
    suggest = list(act.suggest) if reask and act.heard is not None else []
    _answered(
        turn,
        pending,
        act.text,
        act.answer,
        {"value": None},
        trace,
        unclear=True,
        reask=reask,
        suggest=suggest,
    )
    if reask:
        again = (
            heard(pending.question.object, act.heard, act.suggest)
            if act.heard is not None
            else reask_text(pending.question, s.domain)
        )
        turn.replies.append(Reply("reask", again, question_seq=pending.seq))
    else:
        turn.replies.append(Reply("info", "Let's move on; I'll learn from what you do."))
        _propose_next(turn)


def _answered(
    turn: Turn,
    pending: PendingQuestion,
    text: str,
    parsed: ParsedAnswer | None,
    evidence: dict[str, Any],
    act: dict[str, Any],
    *,
    unclear: bool = False,
    unsure: bool = False,
    reask: bool = False,
    suggest: list[str] | None = None,
) -> None:
    payload: dict[str, Any] = {
        "question_seq": pending.seq,
        "text": text,
        "parse": _parse_json(parsed),
        "evidence": evidence,
        "unclear": unclear,
        "act": act,
    }
    if unclear:
        payload["reask"] = reask
    if unsure:
        payload["unsure"] = True
    if suggest:
        payload["suggest"] = suggest
    turn.emit("answered", payload)


def _parse_json(parsed: ParsedAnswer | None) -> dict[str, Any] | None:
    if parsed is None:
        return None
    return {
        "value": candidate_json(parsed.value),
        "probabilities": [[candidate_json(v), p] for v, p in parsed.probabilities],
    }


def _act_on_proposal(turn: Turn, act: DialogueAct, language: Language, budget: TurnBudget) -> None:
    s = turn.session
    if s.proposal is None:  # checked by `chat`
        raise ConflictError("nothing is proposed")
    obj, robot = s.proposal
    trace = act.trace()
    if act.kind == "acceptance" and act.object is not None:
        _feedback(turn, "acceptance", act.object, act.location, act.text, trace)
        _after_feedback(turn, language, budget)
        return
    if act.kind == "correction":
        if act.object is None or act.location is None:
            _ask_which_or_where(turn, act, trace)
            return
        _feedback(turn, "correction", act.object, act.location, act.text, trace)
        _after_feedback(turn, language, budget)
        return
    labels = places_list(s.domain)
    if act.kind == "question":
        turn.emit(
            "said",
            {
                "text": act.text,
                "meaning": "question",
                "awaiting_location": s.awaiting_location,
                "act": trace,
            },
        )
        because = "That is where I expect things like it to go. " if act.why else ""
        turn.replies.append(
            Reply(
                "reask",
                f"{because}Should the {obj} stay {place_phrase(s.domain, robot)}, or go somewhere "
                f"else ({labels})?",
            )
        )
        return
    turn.emit(
        "said",
        {
            "text": act.text,
            "meaning": "unclear",
            "awaiting_location": s.awaiting_location,
            "act": trace,
        },
    )
    if act.object is not None and act.object != obj:
        turn.replies.append(
            Reply(
                "reask",
                f"Where should the {act.object} go? Say it with the place, like "
                f'"the {act.object} goes {place_phrase(s.domain, s.domain.locations[0].id)}".',
            )
        )
        return
    turn.replies.append(
        Reply(
            "reask",
            f"Sorry, I didn't catch that. Should the {obj} stay {place_phrase(s.domain, robot)}, "
            f"or go somewhere else ({labels})?",
        )
    )


def _ask_which_or_where(turn: Turn, act: DialogueAct, trace: dict[str, Any]) -> None:
    """A correction without an object it can apply to, or without a place: asked, not guessed."""
    s = turn.session
    proposal = s.proposal[0] if s.proposal is not None and s.pending is None else None
    if act.object is None:
        said: dict[str, Any] = {
            "text": act.text,
            "meaning": "which object",
            "awaiting_location": False,
            "act": trace,
        }
        if act.location is not None:
            said["which_location"] = act.location  # the reply need only name the object
        turn.emit("said", said)
        turn.replies.append(Reply("question", which_object(act.candidates, act.named)))
        return
    awaiting = act.object == proposal
    turn.emit(
        "said",
        {
            "text": act.text,
            "meaning": "rejected" if awaiting else "where",
            "awaiting_location": awaiting,
            "act": trace,
        },
    )
    if act.relative is not None:
        start = s.domain.location(act.relative.start).label
        lead = f'I can\'t find a place "{act.relative.phrase}" from the {start}. '
    else:
        lead = ""
    if awaiting:
        turn.replies.append(Reply("question", f"{lead}Where should the {act.object} go instead?"))
    else:
        turn.replies.append(
            Reply(
                "question",
                f"{lead}Where should the {act.object} go? Please say it with the place, like "
                f'"the {act.object} goes {place_phrase(s.domain, s.domain.locations[0].id)}".',
            )
        )
