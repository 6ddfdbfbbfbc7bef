"""Validation: the rules a candidate wording must pass before anyone sees it."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

from dialogue.lexicon import lexicon
from dialogue.phrasing._templates import PhrasingError, _plural_name
from inference.domain import Domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)

_LEX = lexicon()

Rule = Literal[
    "empty",
    "newline",
    "markup",
    "not_question",
    "several_questions",
    "too_long",
    "repeated",
    "unfinished",
    "object_missing",
    "feature_missing",
    "feature_extra",
    "value_missing",
    "value_extra",
    "target_missing",
    "location_extra",
    "negated",
    "agreement",
    "verb_missing",
    "possessive",
]

MAX_WORDS = 25


@dataclass(frozen=True, slots=True)
class Failure:
    """One validation rule a candidate breaks, and what exactly is wrong."""

    rule: Rule
    detail: str

    def __str__(self) -> str:
        return f"{self.rule}: {self.detail}" if self.detail else self.rule


_MARKUP = re.compile(
    r"<\||\|>|\{\{|\}\}|\{%|%\}|<<|>>|im_start|im_end|endoftext|"
    r"^\s*(assistant|user|system|draft|object|choices|question|items|place|reword)\s*:",
    re.IGNORECASE,
)
# A question about where things go says so with one of these ("Where can I get a shirt?" and
# "Does the sweater please the basket?" do not).
_PLACEMENT_VERB = re.compile(
    r"\b(belongs?|go|goes|going|placed?|put|puts|kept|keep|stays?|stored?|sits?|be|"
    r"lives?|fits?|move|moved|washed?|sorted?|found|like|want|prefer)\b"
)
_NEGATION = re.compile(r"\b(not|never|no|none|nothing|neither|nor)\b|n't\b", re.IGNORECASE)
# Words a label may share with others without naming a place by themselves.
_LABEL_STOPWORDS = frozenset(
    {"the", "of", "and", "a", "an", "in", "on", "at", "to", "by", "with", "for"}
)

# The words a question may use for a feature, by the feature's name (the lexicon's
# [phrasing.feature_words]). A domain not listed there still works through its own feature names.
FEATURE_SYNONYMS = _LEX.feature_words


def validate(text: str, question: Question, domain: Domain) -> tuple[Failure, ...]:
    """Every rule `text` breaks as a phrasing of `question`; empty when it is acceptable.

    Generic rules: one question (ends with '?', no other '?'), at most MAX_WORDS words, one line,
    no template or ChatML leftovers, no run of three words said twice.

    By kind: a feature question names the object, every offered feature (by a synonym) and no
    other feature; a hypothesis question names every condition value and the target, and no
    other value or place; a state question names the object and its place and no other; a
    location question names the object and either no place or all of them. Yes/no questions
    must not be negated, since that would flip what "yes" means, and a hypothesis question's
    opening verb must agree with its subject ("Do glass items", not "Does"; "Are the socks").
    Questions about places must use a placement verb (belong, go, put, kept...).
    """
    stripped = text.strip()
    if not stripped:
        return (Failure("empty", ""),)
    failures: list[Failure] = []
    if "\n" in stripped or "\r" in stripped:
        failures.append(Failure("newline", ""))
    markup = _MARKUP.search(stripped)
    if markup:
        failures.append(Failure("markup", repr(markup.group(0).strip())))
    if not stripped.endswith("?"):
        failures.append(Failure("not_question", "does not end with '?'"))
    if stripped.count("?") > 1:
        failures.append(Failure("several_questions", f"{stripped.count('?')} question marks"))
    words = len(stripped.split())
    if words > MAX_WORDS:
        failures.append(Failure("too_long", f"{words} words > {MAX_WORDS}"))
    repeated = _repeated_phrase(stripped.lower())
    if repeated:
        failures.append(Failure("repeated", repr(repeated)))
    failures.extend(_content_failures(stripped.lower(), question, domain))
    return tuple(failures)


def _repeated_phrase(text: str, n: int = 3) -> str | None:
    """The first run of `n` words said twice ("on the top shelf, the top shelf"), if any."""
    words = re.findall(r"[a-z']+", text)
    seen: set[tuple[str, ...]] = set()
    for i in range(len(words) - n + 1):
        gram = tuple(words[i : i + n])
        if gram in seen:
            return " ".join(gram)
        seen.add(gram)
    return None


def _content_failures(text: str, question: Question, domain: Domain) -> Iterable[Failure]:
    # Object and cover names are masked first: "the yellow glass cup" is the object, not an
    # offer of the values yellow, glass and cup.
    names = [question.object]
    if isinstance(question, HypothesisQuestion):
        names += list(question.covers)
    if not isinstance(question, HypothesisQuestion) and not _names_object(text, question.object):
        yield Failure("object_missing", question.object)
    # "the bottle of antibiotics's strength": an "X of Y" name takes its possessive on X.
    if " of " in question.object and f"{question.object.lower()}'s" in text:
        yield Failure("possessive", f"{question.object}'s")
    masked = _mask(text, sorted(names, key=len, reverse=True))
    if not isinstance(question, FeatureQuestion) and not _PLACEMENT_VERB.search(masked):
        yield Failure("verb_missing", "says nothing about putting it somewhere")
    if isinstance(question, FeatureQuestion):
        yield from _feature_failures(masked, question, domain)
        yield from _place_failures(masked, (), domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
    elif isinstance(question, HypothesisQuestion):
        values = tuple(value for _, value in question.condition)
        for value in values:
            if not _mentions(masked, value):
                yield Failure("value_missing", value)
        yield from _value_failures(masked, values, domain)
        yield from _place_failures(masked, question.locations, domain, question.target)
        yield from _negation_failures(masked)
        yield from _agreement_failures(text, plural=bool(question.condition))
    elif isinstance(question, StateQuestion):
        yield from _place_failures(masked, (question.location,), domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
        yield from _negation_failures(masked)
        yield from _agreement_failures(text, plural=_plural_name(question.object))
    elif isinstance(question, LocationQuestion):
        yield from _place_failures(masked, None, domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
        yield from _agreement_failures(text, plural=_plural_name(question.object))


def _pattern(phrase: str) -> re.Pattern[str]:
    """A phrase as whole words, any spacing, with an optional plural ending."""
    words = [re.escape(w) for w in phrase.lower().replace(",", " ").split()]
    return re.compile(r"(?<![a-z])" + r"\s+".join(words) + r"(?:s|es)?(?![a-z])")


def _mentions(text: str, phrase: str) -> bool:
    return bool(phrase.strip()) and _pattern(phrase).search(text) is not None


def _mask(text: str, phrases: Iterable[str]) -> str:
    for phrase in phrases:
        if phrase.strip():
            text = _pattern(phrase).sub(" _ ", text)
    return text


def _head_words(name: str) -> set[str]:
    """The words that name an object on their own: 'cup' of 'yellow glass cup', and both 'can'
    and 'beans' of 'small can of beans'."""
    words = name.lower().split()
    heads = {words[-1]}
    if "of" in words[1:-1]:
        heads.add(words[words.index("of") - 1])
    return heads


def _names_object(text: str, name: str) -> bool:
    return _mentions(text, name) or any(_mentions(text, w) for w in _head_words(name))


def _own_values(name: str, domain: Domain) -> tuple[str, ...]:
    """The object's own feature values (when it is a domain object) and its name's words."""
    values = list(name.lower().split())
    try:
        values += [value for _, value in domain.object(name).features]
    except KeyError:
        pass
    return tuple(values)


def _feature_words(domain: Domain) -> dict[str, tuple[str, ...]]:
    """Each feature's words in this domain; a word that is another feature's name, or that two
    features share, names neither."""
    names = domain.feature_names
    raw = {
        f: tuple(dict.fromkeys((f, f.replace("_", " "), *FEATURE_SYNONYMS.get(f, ()))))
        for f in names
    }
    counts = Counter(w for words in raw.values() for w in words)
    return {
        f: tuple(w for w in words if w == f or (w not in names and counts[w] == 1))
        for f, words in raw.items()
    }


def _feature_failures(text: str, question: FeatureQuestion, domain: Domain) -> Iterable[Failure]:
    text = _mask_places(text, domain)
    words = _feature_words(domain)
    every = sorted({w for ws in words.values() for w in ws}, key=len, reverse=True)
    # "what kind of fabric" names the fabric, not a kind.
    alternatives = "|".join(re.escape(w) for w in every)
    text = re.sub(rf"\b(?:kind|type|sort) of (?:the |its |their )?({alternatives})\b", r"\1", text)
    for feature in domain.feature_names:
        said = any(_mentions(text, w) for w in words[feature])
        if feature in question.features and not said:
            yield Failure("feature_missing", feature)
        elif feature not in question.features and said:
            yield Failure("feature_extra", feature)


def _mask_places(text: str, domain: Domain) -> str:
    labels = [label for label, _ in _labelled_sets(domain)]
    return _mask(text, sorted(labels, key=len, reverse=True))


def _value_failures(text: str, allowed: Sequence[str], domain: Domain) -> Iterable[Failure]:
    text = _mask_places(text, domain)
    allowed_lower = {a.lower() for a in allowed}
    for feature in domain.features:
        for value in feature.values:
            if value.lower() not in allowed_lower and _mentions(text, value):
                yield Failure("value_extra", f"{feature.name}={value}")


def _labelled_sets(domain: Domain) -> list[tuple[str, frozenset[str]]]:
    sets = [(loc.label, frozenset({loc.id})) for loc in domain.locations]
    return sets + [(group, frozenset(members)) for group, members in domain.location_groups]


def _label_words(label: str) -> set[str]:
    return {w for w in label.lower().replace(",", " ").split() if w not in _LABEL_STOPWORDS}


def _place_failures(
    text: str, locations: Sequence[str] | None, domain: Domain, target: str | None = None
) -> Iterable[Failure]:
    """Places named in `text` against the places the question offers.

    `locations` () offers no place, None offers none or all of them, and otherwise the text must
    name the target (the label of those locations) and no word of any other place's label, except
    words of labels that contain the target (the 'top rack' of 'top rack, left').
    """
    labelled = _labelled_sets(domain)
    vocabulary = set().union(*(_label_words(label) for label, _ in labelled))
    said = {w for w in vocabulary if _mentions(text, w)}
    if locations is None:
        unnamed = [
            loc.label
            for loc in domain.locations
            if not all(_mentions(text, w) for w in _label_words(loc.label))
        ]
        if said and unnamed:
            yield Failure(
                "location_extra",
                f"names some places ({', '.join(sorted(said))}) but not {', '.join(unnamed)}",
            )
        return
    if not locations:
        for word in sorted(said):
            yield Failure("location_extra", word)
        return
    wanted = frozenset(locations)
    if target is None:
        target = next((label for label, ids in labelled if ids == wanted), None)
        if target is None:
            raise PhrasingError(f"no location or group label for {sorted(wanted)}")
    allowed = _label_words(target).union(
        *(_label_words(label) for label, ids in labelled if ids >= wanted)
    )
    missing = [w for w in sorted(_label_words(target)) if not _mentions(text, w)]
    if missing:
        yield Failure("target_missing", f"{target} (no {', '.join(missing)})")
    for word in sorted(said - allowed):
        yield Failure("location_extra", word)


_SINGULAR_VERBS = frozenset({"does", "is", "was", "has"})
_PLURAL_VERBS = frozenset({"do", "are", "were", "have"})


_WH_WORDS = frozenset({"where", "which", "what", "how", "why", "when"})


def _agreement_failures(text: str, *, plural: bool) -> Iterable[Failure]:
    """The opening verb agrees with the subject: "Do glass items", "Where do the socks go"."""
    words = text.split()
    if words and words[0] in _WH_WORDS:
        words = words[1:]
    verb = words[0] if words else ""
    if len(words) > 1 and words[1] in ("you", "i", "we"):
        return  # "Where do you want the case?": the verb's subject is the person, not the object
    if verb in (_SINGULAR_VERBS if plural else _PLURAL_VERBS):
        yield Failure("agreement", f"{verb!r} with a {'plural' if plural else 'singular'} subject")


def _negation_failures(text: str) -> Iterable[Failure]:
    negation = _NEGATION.search(text)
    if negation:
        yield Failure("negated", repr(negation.group(0)))
