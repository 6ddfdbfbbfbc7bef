"""Reading a chat message once, as a dialogue act with its slots, before anything acts on it.

A message is one of:

- an **answer** to the pending question (its reading; a value the object does not have is
  `heard`, and makes the answer unclear);
- **unsure**: the person does not know ("I don't know", "not sure", "skip"), which ends the
  question without evidence;
- a **correction** naming an object and a location ("no, one lower", "actually, the red bowl
  goes on the top rack"); the location is None for a bare "no", the object None when the message
  names an object that cannot be the one meant (several fit, or it is not placed);
- an **acceptance** of the proposal;
- a **question** back to the robot ("why?", "can you repeat that?");
- or something **other** that could not be read.

`read_message` finds the slots that need no model with pure functions (`reference`: the objects
named, a place relative to another, a value heard; grounding: whether the text names a place,
says yes/no, says it does not know) and then reads the message once against one closed question
with `Language.read` (grounding, and the model where grounding is unsure and the turn's budget
allows). `turns` acts on the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from dialogue.lexicon import lexicon
from dialogue.parsing import (
    AskConfirm,
    Asked,
    AskFeatures,
    AskLocation,
    CandidateValue,
    ParseContext,
    ParsedAnswer,
    asked_for,
    candidates,
    ground,
    make_parsed,
    normalise,
)
from dialogue.sessions.budget import TurnBudget
from dialogue.sessions.language import Language, Reading
from dialogue.sessions.reference import (
    Heard,
    Relative,
    Tokens,
    mentioned_objects,
    names_head,
    reference_place,
    relative_place,
    says_any,
    value_not_had,
    vocabulary,
    without_label_words,
    without_labels,
    without_phrases,
)
from dialogue.sessions.session import PendingQuestion, Session
from dialogue.sessions.wording import place
from inference.codec import answer_value_to_json
from inference.domain import Domain

ActKind = Literal["answer", "unsure", "correction", "acceptance", "question", "other"]

_LEX = lexicon()
_REPEAT = tuple(tuple(normalise(p)) for p in _LEX.repeat_requests)
# The share of a suggestion's "yes" the reading of it keeps ("did you mean its material?" "yes").
_SUGGESTION_YES = 0.9


@dataclass(frozen=True, slots=True)
class DialogueAct:
    """One message, read: what kind of act it is and its slots (see the module docstring)."""

    kind: ActKind
    text: str
    object: str | None = None
    location: str | None = None
    # When `object` is None: the placed objects it may mean, and the objects it named.
    candidates: tuple[str, ...] = ()
    named: tuple[str, ...] = ()
    answer: ParsedAnswer | None = None
    heard: Heard | None = None
    # For a `heard` value: the features the robot asks whether the person meant.
    suggest: tuple[str, ...] = ()
    relative: Relative | None = None
    # The placed object whose place the message named ("next to the mug").
    reference: str | None = None
    why: bool = False
    reading: Reading | None = None

    def trace(self) -> dict[str, Any]:
        """The act as the session log records it: kind, slots, and how it was read."""
        out: dict[str, Any] = {"kind": self.kind}
        if self.object is not None:
            out["object"] = self.object
        if self.location is not None:
            out["location"] = self.location
        if self.candidates:
            out["candidates"] = list(self.candidates)
        if self.named:
            out["named"] = list(self.named)
        if self.heard is not None:
            out["heard"] = {
                "feature": self.heard.feature,
                "value": self.heard.heard,
                "actual": self.heard.actual,
            }
        if self.relative is not None:
            out["relative"] = {
                "phrase": self.relative.phrase,
                "from": self.relative.start,
                "to": self.relative.location,
            }
        if self.reference is not None:
            out["reference"] = self.reference
        if self.answer is not None:
            out["value"] = candidate_json(self.answer.value)
        out["read"] = (
            self.reading.trace()
            if self.reading is not None
            else {"by": "grounding", "reason": "its slots, from its words alone"}
        )
        return out


def candidate_json(value: CandidateValue) -> Any:
    """A reading's value as the log writes answers (a feature set as a sorted list)."""
    return answer_value_to_json(frozenset(value) if isinstance(value, tuple) else value)


def read_message(
    session: Session, text: str, language: Language, budget: TurnBudget
) -> DialogueAct:
    """The one reading of `text` in `session`'s state (the pending question, else the
    proposal); at most one model reading, within `budget`."""
    tokens = tuple(normalise(text))
    clean = without_labels(tokens, session.domain)
    if session.which_location is not None:
        which = _which_one(session, session.which_location, text, clean)
        if which is not None:
            return which
    if session.pending is not None:
        return _while_asked(session, session.pending, text, tokens, clean, language, budget)
    if session.proposal is None:
        return DialogueAct("other", text)
    return _on_proposal(session, session.proposal, text, tokens, clean, language, budget)


# ---------------------------------------------------------------- while a question is pending


def pending_reading(domain: Domain, pending: PendingQuestion) -> tuple[Asked, ParseContext]:
    """What a message is read against while `pending` waits for its answer: the question as the
    parser sees it (in the words the person was asked), and its object."""
    return asked_for(pending.question, domain, pending.text), _context(
        domain, pending.question.object
    )


def _while_asked(
    session: Session,
    pending: PendingQuestion,
    text: str,
    tokens: Tokens,
    clean: Tokens,
    language: Language,
    budget: TurnBudget,
) -> DialogueAct:
    domain = session.domain
    question = pending.question
    correction = _correction_of_another(session, text, clean, question.object)
    if correction is not None:
        return correction
    asked, context = pending_reading(domain, pending)
    unsure = vocabulary().unsure
    if tokens in unsure:  # the whole message: "not sure", "skip", "pass"
        return DialogueAct("unsure", text, object=question.object)
    if says_any(tokens, unsure):  # "I don't know, maybe the colour" is an answer
        g = ground(text, asked, context)
        value = make_parsed(asked, g.probs).value
        if "no-evidence" in g.flags or value is None or value == "unsure":
            return DialogueAct("unsure", text, object=question.object)
    reading = language.read(text, asked, context, budget)
    parsed = reading.parsed
    if pending.suggest and isinstance(asked, AskFeatures) and parsed.unclear:
        if _confirm_by_grounding(text, "Did you mean that?", domain) == "yes":
            parsed = _suggested(asked, pending.suggest)
            return DialogueAct(
                "answer", text, object=question.object, answer=parsed, reading=reading
            )
    if parsed.value == "unsure":
        return DialogueAct("unsure", text, object=question.object, answer=parsed, reading=reading)
    if parsed.unclear:
        if _asks_back(text, tokens):
            why = says_any(tokens, vocabulary().why)
            return DialogueAct("question", text, question.object, why=why, reading=reading)
        return DialogueAct("other", text, question.object, answer=parsed, reading=reading)
    if isinstance(asked, AskFeatures) and isinstance(parsed.value, tuple):
        obj = domain.object(question.object)
        heard = value_not_had(clean, domain, obj, asked.features)
        if heard is not None and heard.feature in parsed.value:
            return DialogueAct(
                "answer",
                text,
                question.object,
                answer=parsed,
                heard=heard,
                suggest=parsed.value,
                reading=reading,
            )
    return DialogueAct("answer", text, question.object, answer=parsed, reading=reading)


def _which_one(session: Session, location: str, text: str, clean: Tokens) -> DialogueAct | None:
    """The reply to "Which one do you mean?": one placed object named, and no other place, is
    the correction the robot asked about, with the place said before."""
    mention = mentioned_objects(clean, session.domain, session.placements)
    if len(mention.placed) != 1:
        return None
    place = _place_by_grounding(text, session.domain)
    if place is not None and place != location:
        return None
    return DialogueAct("correction", text, mention.placed[0], location)


def _correction_of_another(
    session: Session, text: str, clean: Tokens, asked_about: str
) -> DialogueAct | None:
    """A message that names another object than the one asked about, with a place for it."""
    domain, placements = session.domain, session.placements
    found = reference_place(clean, domain, placements, skip=None)
    rest = found[2] if found is not None else clean
    mention = mentioned_objects(rest, domain, placements)
    if not mention.named or asked_about in mention.named:
        return None
    # An answer speaks of values ("glass things go on top"): a correction names the thing.
    if not all(names_head(rest, name) for name in mention.named):
        return None
    target = mention.placed[0] if len(mention.placed) == 1 else None
    return _correction(session, text, rest, target, mention.placed, mention.named, found)


def _correction(
    session: Session,
    text: str,
    rest: Tokens,
    target: str | None,
    candidates: tuple[str, ...],
    named: tuple[str, ...],
    found: tuple[str, str, Tokens] | None,
) -> DialogueAct | None:
    """A correction of `target` (None: unclear which) if the message gives it a place."""
    domain = session.domain
    start = _where(session, target)
    relative = relative_place(rest, domain, start) if start is not None else None
    if found is not None:
        location: str | None = found[1]
    elif relative is not None:
        location = relative.location
    else:
        location = _place_by_grounding(text, domain)
        if location is None:
            return None
    if target is None:
        return DialogueAct("correction", text, None, location, candidates, named, relative=relative)
    return DialogueAct(
        "correction",
        text,
        target,
        location,
        relative=relative,
        reference=found[0] if found is not None else None,
    )


def _where(session: Session, obj: str | None) -> str | None:
    if obj is None:
        return None
    if session.proposal is not None and session.proposal[0] == obj:
        return session.proposal[1]
    return session.placements.get(obj)


# ---------------------------------------------------------------- feedback on the proposal


def _on_proposal(
    session: Session,
    proposal: tuple[str, str],
    text: str,
    tokens: Tokens,
    clean: Tokens,
    language: Language,
    budget: TurnBudget,
) -> DialogueAct:
    domain = session.domain
    obj, robot = proposal
    shown = {**session.placements, obj: robot}
    found = reference_place(clean, domain, session.placements, skip=obj)
    rest = found[2] if found is not None else clean
    mention = mentioned_objects(rest, domain, shown)
    if mention.named and obj not in mention.named:
        target = mention.placed[0] if len(mention.placed) == 1 else None
        act = _correction(session, text, rest, target, mention.placed, mention.named, found)
        if act is not None:
            return act
        if target is not None:
            # Another object named, but no place for it: not feedback on this proposal.
            return DialogueAct("other", text, target, named=mention.named)
    relative = relative_place(rest, domain, robot)
    if found is not None or relative is not None:
        location = found[1] if found is not None else relative.location if relative else None
        kind: ActKind = "acceptance" if location == robot else "correction"
        reference = found[0] if found is not None else None
        return DialogueAct(kind, text, obj, location, relative=relative, reference=reference)
    context = _context(domain, obj)
    where = _all_locations(domain)
    # "that's the right spot" says yes; it names no place
    place_text = " ".join(without_phrases(tokens, vocabulary().yes_idioms))
    names_a_place = "no-evidence" not in ground(place_text, where, context).flags
    if session.awaiting_location or names_a_place:
        reading = language.read(place_text, where, context, budget)
        value = reading.value
        if isinstance(value, str):
            verdict: ActKind = "acceptance" if value == robot else "correction"
            return DialogueAct(verdict, text, obj, value, reading=reading)
        if session.awaiting_location:
            return _unread(text, tokens, obj, reading)
        # It names a place, but which is unclear: a yes or no in the rest of it still counts.
        rest_text = " ".join(without_label_words(tokens, domain))
        said = _confirm_by_grounding(rest_text, _proposal_question(domain, obj, robot), domain)
        return _verdict(text, tokens, obj, said, reading)
    asked = AskConfirm(_proposal_question(domain, obj, robot))
    reading = language.read(text, asked, context, budget)
    return _verdict(text, tokens, obj, reading.value, reading)


def _verdict(text: str, tokens: Tokens, obj: str, value: object, reading: Reading) -> DialogueAct:
    if value == "yes":
        return DialogueAct("acceptance", text, obj, reading=reading)
    if value == "no":
        return DialogueAct("correction", text, obj, None, reading=reading)
    return _unread(text, tokens, obj, reading)


def _unread(text: str, tokens: Tokens, obj: str, reading: Reading) -> DialogueAct:
    if _asks_back(text, tokens):
        why = says_any(tokens, vocabulary().why)
        return DialogueAct("question", text, obj, why=why, reading=reading)
    return DialogueAct("other", text, obj, reading=reading)


# ---------------------------------------------------------------- helpers


def _context(domain: Domain, obj: str) -> ParseContext:
    return ParseContext.from_domain(domain, domain.object(obj))


def _all_locations(domain: Domain) -> AskLocation:
    return AskLocation(tuple((loc.id, loc.label) for loc in domain.locations))


def _proposal_question(domain: Domain, obj: str, robot: str) -> str:
    # Not "...Is that right?": grounding would hear the side "right" in the question.
    return f"Should the {obj} go {place(domain, robot)}?"


def _place_by_grounding(text: str, domain: Domain) -> str | None:
    """The location the text names, by grounding alone, or None (grounding reads a place from
    the labels alone: the object in the context does not matter)."""
    asked = _all_locations(domain)
    value = make_parsed(
        asked, ground(text, asked, _context(domain, domain.objects[0].name)).probs
    ).value
    return value if isinstance(value, str) else None


def _confirm_by_grounding(text: str, question: str, domain: Domain) -> object:
    asked: Asked = AskConfirm(question)
    locations = tuple((loc.id, loc.label) for loc in domain.locations)
    context = ParseContext("", (), locations=locations)
    return make_parsed(asked, ground(text, asked, context).probs).value


def _suggested(asked: AskFeatures, features: tuple[str, ...]) -> ParsedAnswer:
    """The reading of "yes" to "did you mean its material?": the suggested features."""
    options = candidates(asked)
    rest = (1 - _SUGGESTION_YES) / (len(options) - 1)
    chosen = tuple(sorted(features))
    return make_parsed(asked, [_SUGGESTION_YES if c == chosen else rest for c in options])


def _asks_back(text: str, tokens: Tokens) -> bool:
    """A question to the robot: it opens like one and ends in '?', or asks to hear it again."""
    if says_any(tokens, _REPEAT):
        return True
    return (
        text.rstrip().endswith("?") and bool(tokens) and tokens[0] in vocabulary().question_openers
    )
