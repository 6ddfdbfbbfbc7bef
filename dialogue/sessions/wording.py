"""What the robot says back: where a thing goes, what it understood, what it heard.

The questions themselves are worded by `dialogue.phrasing`; these are the robot's other lines.
"""

from __future__ import annotations

from collections.abc import Sequence

import inference as inf
from dialogue.lexicon import lexicon
from dialogue.phrasing import place_phrase, target_phrase
from dialogue.sessions.reference import Heard
from inference.domain import Domain

_LEX = lexicon()


def place(domain: Domain, location_id: str) -> str:
    """'on the top rack, left' / 'in the whites basket': the location's own phrase, as the
    questions say it (`dialogue.phrasing.place_phrase`)."""
    return place_phrase(domain, location_id)


def is_plural(name: str) -> bool:
    """'black denim trousers' are, 'small can of beans' is (as the question templates judge)."""
    words = name.lower().split()
    return "of" not in words and words[-1].endswith("s") and not words[-1].endswith("ss")


def feature_name(feature: str) -> str:
    return _LEX.feature_display.get(feature, feature.replace("_", " "))


def _join(words: Sequence[str], conjunction: str) -> str:
    if len(words) <= 1:
        return "".join(words)
    return f"{', '.join(words[:-1])} {conjunction} {words[-1]}"


def understood(question: inf.Question, value: inf.AnswerValue | None, domain: Domain) -> str:
    """'Got it: the material matters, not the color or the type.': the answer as read."""
    if value is None or value == "unsure":
        return "Okay, you're not sure. I'll learn from what you do."
    if isinstance(question, inf.FeatureQuestion) and isinstance(value, frozenset):
        chosen = [feature_name(f) for f in question.features if f in value]
        rest = [feature_name(f) for f in question.features if f not in value]
        if not chosen:
            if len(rest) == 1:
                return f"Got it: the {rest[0]} didn't matter."
            return f"Got it: none of {_join(['the ' + r for r in rest], 'and')} mattered."
        verb = "matters" if len(chosen) == 1 else "matter"
        said = _join([f"the {c}" for c in chosen], "and")
        if rest:
            return f"Got it: {said} {verb}, not {_join([f'the {r}' for r in rest], 'or')}."
        return f"Got it: {said} {verb}."
    if isinstance(question, inf.LocationQuestion) and isinstance(value, str):
        verb = "go" if is_plural(question.object) else "goes"
        return f"Got it: the {question.object} {verb} {place(domain, value)}."
    if isinstance(question, inf.HypothesisQuestion):
        items = " ".join(v for _, v in question.condition) + " items"
        where = _target_place(question, domain)
        if value == "yes":
            return f"Got it: {items} go {where}."
        return f"Got it: not all {items} go {where}."
    if isinstance(question, inf.StateQuestion):
        verb = "are" if is_plural(question.object) else "is"
        where = place(domain, question.location)
        if value == "yes":
            return f"Got it: the {question.object} {verb} right {where}."
        return f"Got it: the {question.object} {verb} not right {where}."
    return "Thanks, that helps."


def _target_place(question: inf.HypothesisQuestion, domain: Domain) -> str:
    if len(question.locations) == 1:
        return place(domain, question.locations[0])
    return target_phrase(question.target, domain)  # a group's label, such as "top rack"


def heard(obj: str, what: Heard, suggest: Sequence[str]) -> str:
    """'The purple plastic plate is plastic, not glass: did you mean its material?'"""
    verb = "are" if is_plural(obj) else "is"
    its = "their" if is_plural(obj) else "its"
    meant = _join([feature_name(f) for f in suggest] or [feature_name(what.feature)], "and")
    return f"The {obj} {verb} {what.actual}, not {what.heard}: did you mean {its} {meant}?"


def which_object(candidates: Sequence[str], named: Sequence[str]) -> str:
    """Asking which object a correction meant."""
    if candidates:
        options = _join([f"the {c}" for c in candidates], "or")
        return f"Which one do you mean: {options}?"
    if named:
        return (
            f"The {named[0]} has not been placed yet, so I can't move it. "
            "Which object did you mean?"
        )
    return "Which object did you mean?"
