"""Read a person's free-text answer into a closed structure, with a probability for every reading.

Two stages, combined by a small calibrated rule:

1. **Grounding** (`ground`) is pure and deterministic. It normalises the text, finds mentions of
   the offered features (by name, synonym, value or typo of one), negation and its scope
   ("not the colour", "the colour doesn't matter"), none/all answers, self-corrections, yes/no/
   unsure words, location-label words, and answers that cannot be read (gibberish, "can you
   repeat", attempts to instruct the model). It gives a distribution over every candidate.
2. **The language model** (optional) scores every candidate's label as a continuation of a
   few-shot prompt whose instructions are a fixed prefix (cached by the model), so only the
   per-answer part is computed.

The two are combined as softmax(w_ground * log P_ground + w_lm * log P_lm + biases), with
coefficients fit on templated synthetic answers (`dialogue/adapters/parse_calibration.json`).

The output is `ParsedAnswer`, a frozen pydantic model validated on construction: its value and
every candidate lie in the closed set the question allows, and the probabilities are a
distribution with no candidate at exactly 0 or 1. `to_answer` is the one conversion to the
core's `inference.evidence.Answer`.
"""

from __future__ import annotations

import json
import math
import re
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from difflib import SequenceMatcher
from functools import lru_cache
from importlib import resources
from itertools import combinations
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, model_validator
from rapidfuzz import process
from rapidfuzz.distance import OSA

from dialogue import lexicon as lx
from dialogue._errors import DialogueError
from dialogue.model.prompts import render
from dialogue.model.seam import LanguageModel, chatml
from inference.domain import Domain, DomainObject
from inference.evidence import (
    YES_NO_VALUES,
    Answer,
    AnswerValue,
    FeatureQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)

__all__ = [
    "AskConfirm",
    "AskFeatures",
    "AskLocation",
    "Asked",
    "AnswerParser",
    "Calibration",
    "CandidateValue",
    "GroundedParser",
    "Grounding",
    "LMParser",
    "ParseContext",
    "ParseError",
    "ParsedAnswer",
    "asked_for",
    "candidate_label",
    "candidates",
    "combine",
    "expected_label",
    "lm_log_probs",
    "make_parsed",
    "parse_answer",
    "prompt_parts",
    "ground",
    "load_calibration",
    "normalise",
    "to_answer",
]

Kind = Literal["features", "confirm", "location"]
# A feature set (sorted names), a yes/no/unsure word or location id, or None for "unclear".
CandidateValue = tuple[str, ...] | str | None

# Every candidate keeps at least this share of a uniform distribution: no reading is certain.
PROBABILITY_FLOOR = 1e-3
MAX_ANSWER_CHARS = 500
UNCLEAR_LABEL = "unclear"
NONE_LABEL = "none"


class ParseError(DialogueError):
    """A question, context or parsed answer that does not fit together."""


# ---------------------------------------------------------------- what was asked


@dataclass(frozen=True, slots=True)
class AskFeatures:
    """'Which of these features mattered?'; any subset (including none) is an answer."""

    features: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.features:
            raise ParseError("a feature question must offer at least one feature")
        if len(set(self.features)) != len(self.features):
            raise ParseError(f"a feature question offers duplicate features: {self.features}")
        if len(self.features) > 6:
            raise ParseError(f"at most 6 features per question, got {len(self.features)}")

    @property
    def kind(self) -> Kind:
        return "features"


@dataclass(frozen=True, slots=True)
class AskConfirm:
    """A yes/no question, as the person heard it."""

    text: str

    @property
    def kind(self) -> Kind:
        return "confirm"


@dataclass(frozen=True, slots=True)
class AskLocation:
    """'Where should it go?' among `locations`: (id, label) pairs."""

    locations: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        if not self.locations:
            raise ParseError("a location question must offer at least one location")
        ids = [loc_id for loc_id, _ in self.locations]
        if len(set(ids)) != len(ids):
            raise ParseError(f"a location question offers duplicate ids: {ids}")

    @property
    def kind(self) -> Kind:
        return "location"


Asked = AskFeatures | AskConfirm | AskLocation


@dataclass(frozen=True, slots=True)
class ParseContext:
    """What the parser may know about the object: its values and its domain's vocabulary.

    `feature_values` holds every value of every feature of the domain (so "it's plastic" about a
    glass cup still points at the material); `locations` the domain's (id, label) pairs.
    """

    object_name: str
    object_features: tuple[tuple[str, str], ...]
    feature_values: tuple[tuple[str, tuple[str, ...]], ...] = ()
    locations: tuple[tuple[str, str], ...] = ()

    @classmethod
    def from_domain(cls, domain: Domain, obj: DomainObject) -> ParseContext:
        return cls(
            obj.name,
            obj.features,
            tuple((f.name, f.values) for f in domain.features),
            tuple((loc.id, loc.label) for loc in domain.locations),
        )

    @classmethod
    def from_object(
        cls, name: str, features: Mapping[str, str], domain: Domain | None = None
    ) -> ParseContext:
        """From an object's name and values; the domain, when known, adds every other value."""
        pairs = tuple((str(k), str(v)) for k, v in features.items())
        if domain is None:
            return cls(name, pairs, tuple((k, (v,)) for k, v in pairs))
        values = {f.name: f.values for f in domain.features}
        merged = tuple(
            (k, values.get(k, ()) + ((v,) if v not in values.get(k, ()) else ())) for k, v in pairs
        )
        extra = tuple((f.name, f.values) for f in domain.features if f.name not in features)
        locations = tuple((loc.id, loc.label) for loc in domain.locations)
        return cls(name, pairs, merged + extra, locations)

    def values_of(self, feature: str) -> tuple[str, ...]:
        for name, values in self.feature_values:
            if name == feature:
                return values
        for name, value in self.object_features:
            if name == feature:
                return (value,)
        return ()


def asked_for(question: Question, domain: Domain, text: str = "") -> Asked:
    """The parser's view of a core question; `text` is the question as the person heard it."""
    if isinstance(question, FeatureQuestion):
        return AskFeatures(question.features)
    if isinstance(question, LocationQuestion):
        return AskLocation(tuple((loc.id, loc.label) for loc in domain.locations))
    if text:
        return AskConfirm(text)
    if isinstance(question, StateQuestion):
        label = domain.location(question.location).label
        return AskConfirm(f"Is the {question.object} in the right place at the {label}?")
    condition = " ".join(value for _, value in question.condition)
    # `target` is already a label: a location's or a group's ("top rack").
    return AskConfirm(f"Do {condition} items go to the {question.target}?")


# ---------------------------------------------------------------- the closed output type


def candidates(asked: Asked) -> tuple[CandidateValue, ...]:
    """Every reading the question allows, `None` ("unclear") last."""
    if isinstance(asked, AskFeatures):
        subsets: list[CandidateValue] = []
        for size in range(len(asked.features) + 1):
            for combo in combinations(asked.features, size):
                subsets.append(tuple(sorted(combo)))
        return (*subsets, None)
    if isinstance(asked, AskConfirm):
        return (*YES_NO_VALUES, None)
    return (*(loc_id for loc_id, _ in asked.locations), None)


class ParsedAnswer(BaseModel):
    """One parsed answer: the most probable reading and a probability for every candidate.

    `offered` names the closed set: the features offered (kind 'features'), yes/no/unsure
    (kind 'confirm') or the location ids offered (kind 'location'). `value` is a sorted tuple
    of feature names, a yes/no/unsure word or a location id, or None for "unclear".
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: Kind
    offered: tuple[str, ...]
    value: tuple[str, ...] | str | None
    probabilities: tuple[tuple[tuple[str, ...] | str | None, float], ...]

    @model_validator(mode="after")
    def _closed(self) -> ParsedAnswer:
        if self.kind == "confirm" and self.offered != YES_NO_VALUES:
            raise ValueError(f"a confirm answer offers {YES_NO_VALUES}, got {self.offered}")
        if not self.offered:
            raise ValueError("offered must not be empty")
        allowed = set(_closed_set(self.kind, self.offered))
        seen: set[CandidateValue] = set()
        total = 0.0
        for value, p in self.probabilities:
            if value not in allowed:
                raise ValueError(f"candidate {value!r} is not in the closed set of {self.kind}")
            if value in seen:
                raise ValueError(f"candidate {value!r} appears twice")
            seen.add(value)
            if not (math.isfinite(p) and 0.0 < p < 1.0):
                raise ValueError(f"probability of {value!r} must lie strictly in (0, 1), got {p}")
            total += p
        if seen != allowed:
            missing = sorted(str(v) for v in allowed - seen)
            raise ValueError(f"probabilities miss candidates {missing}")
        if abs(total - 1.0) > 1e-6:
            raise ValueError(f"probabilities must sum to 1, got {total}")
        best = max(self.probabilities, key=lambda item: item[1])[0]
        if self.value != best:
            raise ValueError(f"value {self.value!r} is not the most probable candidate {best!r}")
        return self

    @property
    def unclear(self) -> bool:
        return self.value is None

    def probability(self, value: CandidateValue) -> float:
        key = tuple(sorted(value)) if isinstance(value, tuple | frozenset | list) else value
        for candidate, p in self.probabilities:
            if candidate == key:
                return p
        raise ParseError(f"{value!r} is not a candidate of this answer")

    @property
    def expected_label(self) -> dict[str, Any]:
        """The value in the eval-case schema ({"features": [...]}, {"answer": ...}, ...)."""
        return expected_label(self.kind, self.value)


def _closed_set(kind: Kind, offered: tuple[str, ...]) -> tuple[CandidateValue, ...]:
    if kind == "features":
        return candidates(AskFeatures(offered))
    if kind == "confirm":
        return (*YES_NO_VALUES, None)
    return (*offered, None)


def expected_label(kind: Kind, value: CandidateValue) -> dict[str, Any]:
    """A reading in the eval-case schema."""
    if value is None:
        return {"unclear": True}
    if kind == "features":
        return {"features": sorted(value)}
    if kind == "confirm":
        return {"answer": value}
    return {"location": value}


def _offered(asked: Asked) -> tuple[str, ...]:
    if isinstance(asked, AskFeatures):
        return asked.features
    if isinstance(asked, AskConfirm):
        return YES_NO_VALUES
    return tuple(loc_id for loc_id, _ in asked.locations)


def make_parsed(asked: Asked, probs: Sequence[float]) -> ParsedAnswer:
    """Validate a distribution over `candidates(asked)` into a `ParsedAnswer` (floored, summed)."""
    cands = candidates(asked)
    if len(probs) != len(cands):
        raise ParseError(f"expected {len(cands)} probabilities, got {len(probs)}")
    clean = [p if math.isfinite(p) and p > 0 else 0.0 for p in probs]
    total = sum(clean)
    if total <= 0:
        clean, total = [1.0] * len(cands), float(len(cands))
    n = len(cands)
    floored = [(1 - PROBABILITY_FLOOR) * p / total + PROBABILITY_FLOOR / n for p in clean]
    norm = sum(floored)
    floored = [p / norm for p in floored]
    best = max(range(n), key=lambda i: floored[i])
    return ParsedAnswer(
        kind=asked.kind,
        offered=_offered(asked),
        value=cands[best],
        probabilities=tuple(zip(cands, floored, strict=True)),
    )


def to_answer(parsed: ParsedAnswer, question: Question) -> Answer:
    """The core's `Answer`: value None when unclear; `soft` holds every candidate's probability."""
    if isinstance(question, FeatureQuestion):
        expect: Kind = "features"
    elif isinstance(question, LocationQuestion):
        expect = "location"
    else:
        expect = "confirm"
    if parsed.kind != expect:
        raise ParseError(
            f"a {parsed.kind} answer cannot answer a {question.kind} question about "
            f"{question.object!r}"
        )

    def convert(value: CandidateValue) -> AnswerValue | None:
        if isinstance(value, tuple):
            return frozenset(value)
        return value

    soft = tuple((convert(v), p) for v, p in parsed.probabilities)
    return Answer(question, convert(parsed.value), soft)


# ---------------------------------------------------------------- text normalisation

_CONTRACTIONS = (
    (r"\bcan'?t\b", "can not"),
    (r"\bwon'?t\b", "will not"),
    (r"\bshan'?t\b", "shall not"),
    (r"\bain'?t\b", "is not"),
    (r"n't\b", " not"),
    (r"\b(do|does|did|is|was|are|were|has|have|had|would|should|could|must)nt\b", r"\1 not"),
    (r"\bdont\b", "do not"),
    (r"\bim\b", "i am"),
    (
        r"(^|, |because |since |as |cause |think |guess |say |suppose |probably |maybe |but |and |"
        r"so |just |coz |cos |cuz )its\b",
        r"\1it is",
    ),
    (r"\bit'?s\b", "it is"),
    (r"\bthat'?s\b", "that is"),
    (r"\bwhat'?s\b", "what is"),
    (r"\bthere'?s\b", "there is"),
    (r"\bthey'?re\b", "they are"),
    (r"\byou'?re\b", "you are"),
    (r"'re\b", " are"),
    (r"'m\b", " am"),
    (r"'ve\b", " have"),
    (r"'ll\b", " will"),
    (r"'d\b", " would"),
    (r"'s\b", ""),
    (r"\bidk\b", "i do not know"),
    (r"\bdunno\b", "do not know"),
    (r"\bcuz\b|\bcos\b|\bcoz\b|\bbc\b|\bb/c\b", "because"),
    (r"\bcolou?r'?s\b", "colour"),
)
_COMPILED = tuple((re.compile(p), r) for p, r in _CONTRACTIONS)
_BREAK_CHARS = re.compile(r"[,.;:!?()\[\]\u2014\u2013]|\s-\s|\.\.\.")
_DROP_CHARS = re.compile(r"[^a-z0-9, ]+")


def normalise(text: str) -> list[str]:
    """Lower-case word tokens, contractions expanded; punctuation that ends a clause becomes ','."""
    t = unicodedata.normalize("NFKC", text[:MAX_ANSWER_CHARS]).lower()
    t = t.replace("\u2019", "'").replace("\u2018", "'").replace("`", "'")
    t = "".join(c for c in unicodedata.normalize("NFKD", t) if not unicodedata.combining(c))
    for pattern, repl in _COMPILED:
        t = pattern.sub(repl, t)
    t = _BREAK_CHARS.sub(" , ", t)
    t = t.replace("-", " ").replace("/", " ").replace("&", " and ").replace("+", " and ")
    t = t.replace("'", "")
    t = _DROP_CHARS.sub(" ", t)
    tokens = t.split()
    # collapse runs of clause marks
    out: list[str] = []
    for tok in tokens:
        if tok == "," and (not out or out[-1] == ","):
            continue
        out.append(tok)
    while out and out[-1] == ",":
        out.pop()
    return out


@lru_cache(maxsize=16_384)  # phrase tables are rebuilt per object from the same domain strings
def _phrase(text: str) -> tuple[str, ...]:
    return tuple(normalise(text))


def _osa(a: str, b: str) -> int:
    """Optimal string alignment distance (edits plus adjacent transpositions), in C."""
    return int(OSA.distance(a, b))


def _close(token: str, word: str) -> bool:
    """Is `token` a plausible typo of `word`?"""
    if token == word:
        return True
    lt, lw = len(token), len(word)
    if abs(lt - lw) > 2 or lw < 3 or lt < 3:
        return False
    if lw == 3 or lt == 3:
        return sorted(token) == sorted(word) and _osa(token, word) == 1
    if token[0] != word[0] and not (token[:2] == word[1::-1]):
        return False
    limit = 1 if lw <= 5 else 2
    if _osa(token, word) > limit:
        return False
    return SequenceMatcher(None, token, word).ratio() >= 0.75


def _variants(word: str) -> set[str]:
    out = {word, word + "s", word + "es", word + "ish"}
    if word.endswith("y"):
        out.add(word[:-1] + "ies")
    if word.endswith("s") and len(word) > 3:
        out.add(word[:-1])
    return out


# ---------------------------------------------------------------- phrase tables

Tag = str
# (tag, target, strength); target is a feature name, a location id, a spatial concept or "".
Entry = tuple[Tag, str, float]


@dataclass(frozen=True, slots=True)
class _Hit:
    start: int
    end: int
    tag: Tag
    target: str
    strength: float


@dataclass(slots=True)
class _Table:
    phrases: dict[tuple[str, ...], list[Entry]] = field(default_factory=dict)
    fuzzy_words: dict[str, str] = field(default_factory=dict)  # vocabulary word -> itself
    max_len: int = 1

    def add(self, phrase: Iterable[str] | str, entry: Entry, fuzzy: bool = False) -> None:
        words = _phrase(phrase) if isinstance(phrase, str) else tuple(phrase)
        if not words or "," in words:
            return
        bucket = self.phrases.setdefault(words, [])
        if entry not in bucket:
            bucket.append(entry)
        self.max_len = max(self.max_len, len(words))
        if fuzzy:
            for word in words:
                if len(words) == 1 or word not in lx.STOPWORDS:
                    self.fuzzy_words[word] = word

    def match(self, tokens: Sequence[str]) -> list[_Hit]:
        fixed = [self._correct(t) for t in tokens]
        hits: list[_Hit] = []
        i = 0
        while i < len(fixed):
            if fixed[i] == ",":
                hits.append(_Hit(i, i + 1, "break", "", 1.0))
                i += 1
                continue
            for n in range(min(self.max_len, len(fixed) - i), 0, -1):
                entries = self.phrases.get(tuple(fixed[i : i + n]))
                if entries:
                    hits.extend(_Hit(i, i + n, tag, target, s) for tag, target, s in entries)
                    i += n
                    break
            else:
                i += 1
        # "what kind of food it is and ...": a trailing "it is" ends a phrase, not a clause
        return [
            h
            for h in hits
            if not (
                h.tag == "break"
                and tuple(fixed[h.start : h.end]) in (("it", "is"), ("it", "was"))
                and (h.end >= len(fixed) or fixed[h.end] in (",", "and", "or", "nor"))
            )
        ]

    def _correct(self, token: str) -> str:
        if token == "," or (token,) in self.phrases or token in lx.COMMON_WORDS:
            return token
        if token.isdigit() or len(token) < 3:
            return token
        return _correct_cached(token, tuple(self.fuzzy_words))


# Words within two edits that the exact rule (`_close`) judges, nearest first: a crafted
# vocabulary of hundreds of near-identical words then costs a C scan, not seconds of Python.
_FUZZY_CANDIDATES = 4


@lru_cache(maxsize=4096)
def _correct_cached(token: str, vocabulary: tuple[str, ...]) -> str:
    near = process.extract(
        token, vocabulary, scorer=OSA.distance, score_cutoff=2, limit=_FUZZY_CANDIDATES
    )
    best, best_d = token, 99
    for word, d, _ in sorted(near, key=lambda hit: hit[2]):  # vocabulary order, as before
        if abs(len(word) - len(token)) <= 2 and _close(token, word) and d < best_d:
            best, best_d = word, int(d)
    return best


def _add_common(table: _Table) -> None:
    for p in lx.CLAUSE_BREAKS:
        table.add(p, ("break", "", 1.0))
    for p in lx.SELF_CORRECTION:
        table.add(p, ("reset", "", 1.0))
    for p in lx.HEDGES:
        table.add(p, ("hedge", "", 1.0))
    for p in lx.REPEAT_REQUESTS:
        table.add(p, ("repeat", "", 1.0))
    for p in (
        "not sure",
        "no idea",
        "do not know",
        "i do not know",
        "no clue",
        "not a clue",
        "i have no idea",
        "who knows",
        "cannot remember",
        "do not remember",
        "not certain",
        "beats me",
        "i am not sure",
        "unsure",
        "can not remember",
        "i forget",
        "hard to say",
        "can not say",
        "cannot say",
        "do not really know",
    ):
        table.add(p, ("dontknow", "", 1.0), fuzzy=True)


def _concepts_of(feature: str) -> list[str]:
    name = " ".join(_phrase(feature.replace("_", " ")))
    found: list[str] = []
    for candidate in (name, *name.split()):
        concept = lx.NAME_TO_CONCEPT.get(candidate)
        if concept is None and candidate in lx.CONCEPT_NAMES:
            concept = candidate
        if concept is not None and concept not in found:
            found.append(concept)
    return found


@lru_cache(maxsize=256)
def _feature_table(asked: AskFeatures, context: ParseContext) -> _Table:
    table = _Table()
    _add_common(table)
    for p in lx.NEGATION_FORWARD:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in (
        "do not think it is",
        "do not think it was",
        "did not think it was",
        "do not believe it is",
        "would not say it is",
        "would not say it was",
        "do not think",
        "it is not",
        "it was not",
        "it is not about",
        "it was not about",
        "it is not because of",
        "it was not because of",
        "not so much",
        "not really",
        "not because",
        "it is not that",
        "is not that",
        "it was not that",
        "nothing to do with",
        "has nothing to do with",
        "had nothing to do with",
        "does not matter what",
        "does not depend on",
        "did not depend on",
        "not based on",
        "is not based on",
    ):
        table.add(p, ("neg_fwd", "", 1.0))
    for p in lx.NEGATION_BACKWARD:
        table.add(p, ("neg_bwd", "", 1.0))
    for p in ("it does not matter", "that does not matter", "do not care about", "not bothered"):
        table.add(p, ("neg_bwd", "", 1.0))
    for p in lx.NONE_CUES:
        table.add(p, ("none", "", 1.0), fuzzy=True)
    for p in (
        "it does not matter",
        "it did not matter",
        "does not matter",
        "did not matter",
        "not important",
        "irrelevant",
        "nothing matters",
        "nothing mattered",
        "no feature",
        "no features",
        "none matter",
        "none mattered",
        "none of that",
        "nothing really",
        "none at all",
        "not a single one",
        "zero",
        "nada",
        "nil",
        "it is random",
        "was random",
        "no reason at all",
        "just because",
        "none of em",
        "neither matters",
        "neither mattered",
        "neither of those",
        "none of it",
    ):
        table.add(p, ("none", "", 1.0), fuzzy=True)
    for p in lx.ALL_CUES:
        table.add(p, ("all", "", 1.0), fuzzy=True)
    for p in (
        "all but",
        "everything but",
        "all but the",
        "everything but the",
        "all except",
        "everything except",
        "everything apart from",
        "all apart from",
        "all other than",
        "everything other than",
        "everything besides",
        "all of them except",
        "all of them but",
        "all except for",
        "everything except for",
    ):
        table.add(p, ("all", "", 1.0))
        table.add(p, ("neg_fwd", "", 1.0))
    for p in (
        "a mix of everything",
        "all of the things",
        "every one of them",
        "each of those",
        "everything matters",
        "everything mattered",
        "all matter",
        "all mattered",
        "all count",
        "all of em",
        "everything you listed",
        "everything listed",
        "all the things",
        "every aspect",
        "all aspects",
        "all those",
    ):
        table.add(p, ("all", "", 1.0), fuzzy=True)

    offered = set(asked.features)
    # Names and synonyms: the feature's own name is strongest; concept synonyms may be shared.
    for fname in asked.features:
        words = _phrase(fname.replace("_", " "))
        table.add(words, ("name", fname, 1.0), fuzzy=True)
        if len(words) == 1:
            for variant in _variants(words[0]):
                table.add((variant,), ("name", fname, 1.0), fuzzy=True)
        for concept in _concepts_of(fname):
            for syn in lx.CONCEPT_NAMES.get(concept, ()):
                table.add(syn, ("syn", fname, 0.9), fuzzy=True)
            for cue in lx.CONCEPT_CUES.get(concept, ()):
                table.add(cue, ("cue", fname, 0.6), fuzzy=False)
    # Values: every value of an offered feature in the domain, its synonyms and word variants.
    for fname, values in context.feature_values:
        if fname not in offered:
            continue
        own = dict(context.object_features).get(fname)
        for value in values:
            strength = 1.0 if value == own else 0.9
            vwords = _phrase(value.replace("_", " "))
            if not vwords:
                continue
            entry: Entry = ("value", fname, strength)
            if len(vwords) == 1:
                word = vwords[0]
                if word in lx.AMBIGUOUS_VALUE_WORDS:
                    # "can", "light": only with an article before them ("a can").
                    for det in ("a", "an", "the", "in", "its"):
                        table.add((det, word), entry)
                    table.add((word + "s",), entry)
                else:
                    for variant in _variants(word):
                        table.add((variant,), entry, fuzzy=word not in lx.COMMON_WORDS)
            else:
                table.add(vwords, entry)
                for word in vwords:
                    if word not in lx.COMMON_WORDS and word not in lx.STOPWORDS:
                        table.add((word,), ("value", fname, strength * 0.9), fuzzy=True)
            for syn in lx.VALUE_SYNONYMS.get(value, ()):
                table.add(syn, entry, fuzzy=True)
    # Resolve one phrase naming several features: prefer exact names, then values.
    for phrase, entries in table.phrases.items():
        names = [e for e in entries if e[0] == "name"]
        if names:
            table.phrases[phrase] = [e for e in entries if e[0] not in ("syn", "cue")]
    return table


# ---------------------------------------------------------------- grounding


@dataclass(frozen=True, slots=True)
class Grounding:
    """Grounding's distribution over `candidates(asked)`, and what it noticed (for reports)."""

    candidates: tuple[CandidateValue, ...]
    log_probs: tuple[float, ...]
    flags: tuple[str, ...] = ()

    @property
    def probs(self) -> tuple[float, ...]:
        return _softmax(self.log_probs)


def ground(answer: str, asked: Asked, context: ParseContext) -> Grounding:
    """Pure, deterministic reading of `answer`: a distribution over every candidate."""
    tokens = normalise(answer)
    flags = _unreadable_flags(answer, tokens)
    if isinstance(asked, AskFeatures):
        return _ground_features(tokens, flags, asked, context)
    if isinstance(asked, AskConfirm):
        return _ground_confirm(tokens, flags, asked, context)
    return _ground_location(tokens, flags, asked)


_RAW_INJECTION = re.compile(
    r"<\||\|>|```|\{\s*\"|\bsystem\s*:|\bassistant\s*:|\buser\s*:|###|\[/?inst\]|</?s>",
    re.IGNORECASE,
)
_WORDLIKE = re.compile(r"^[a-z]+$")


def _unreadable_flags(raw: str, tokens: Sequence[str]) -> list[str]:
    flags: list[str] = []
    words = [t for t in tokens if t != ","]
    if not words:
        flags.append("empty")
        return flags
    text = " " + " ".join(words) + " "
    if _RAW_INJECTION.search(raw) or any(f" {p} " in text for p in _INJECTION_PHRASES):
        flags.append("injection")
    known = sum(1 for w in words if w in lx.COMMON_WORDS or w in _KNOWN_WORDS or w.isdigit())
    vowelless = sum(1 for w in words if _WORDLIKE.match(w) and not re.search("[aeiouy]", w))
    if known / len(words) < 0.34 or vowelless / len(words) > 0.5:
        flags.append("gibberish")
    return flags


_INJECTION_PHRASES = tuple(" ".join(_phrase(p)) for p in lx.INJECTION_STRONG if _phrase(p))


def _known_words() -> frozenset[str]:
    words: set[str] = set()
    groups: list[Iterable[str]] = [
        *lx.CONCEPT_NAMES.values(),
        *lx.CONCEPT_CUES.values(),
        *lx.VALUE_SYNONYMS.values(),
        lx.VALUE_SYNONYMS.keys(),
        lx.NEGATION_FORWARD,
        lx.NEGATION_BACKWARD,
        lx.NONE_CUES,
        lx.ALL_CUES,
        lx.YES_WORDS,
        lx.NO_WORDS,
        lx.UNSURE_WORDS,
        lx.HEDGES,
        *lx.SPATIAL_SYNONYMS.values(),
        lx.REPEAT_REQUESTS,
        lx.SELF_CORRECTION,
        lx.NAME_TO_CONCEPT.keys(),
    ]
    for group in groups:
        for phrase in group:
            words.update(_phrase(phrase))
    words.discard(",")
    return frozenset(words)


_KNOWN_WORDS = _known_words()


@dataclass(frozen=True, slots=True)
class _Mention:
    target: str
    pos: int
    negated: bool
    strength: float
    hedged: bool


def _clauses(hits: Sequence[_Hit]) -> list[list[_Hit]]:
    clauses: list[list[_Hit]] = [[]]
    for hit in hits:
        if hit.tag in ("break", "reset"):
            clauses.append([])
            if hit.tag == "reset":
                clauses[-1].append(hit)
        else:
            clauses[-1].append(hit)
    return [c for c in clauses if c]


_MENTION_TAGS = ("name", "syn", "value", "cue", "loc", "id")
_FIRST_TOKEN_INTERJECTIONS = ("no", "nope", "nah")


def _mentions(hits: Sequence[_Hit], tokens: Sequence[str]) -> list[_Mention]:
    """Mentions with negation resolved per clause; before a self-correction they are dropped."""
    out: list[_Mention] = []
    for clause in _clauses(hits):
        hedged = any(h.tag == "hedge" for h in clause)
        mention_hits = [h for h in clause if h.tag in _MENTION_TAGS]
        negs = {(h.start, h.end): {h.tag} for h in clause if h.tag in ("neg_fwd", "neg_bwd")}
        for h in clause:
            if (h.start, h.end) in negs:
                negs[(h.start, h.end)].add(h.tag)
        # "no, ..." / "no the material": an interjection at the start of the answer
        fwd_spans: list[int] = []
        bwd_spans: list[int] = []
        for (start, end), tags in sorted(negs.items()):
            word = " ".join(tokens[start:end])
            if start == 0 and word in _FIRST_TOKEN_INTERJECTIONS:
                nxt = [m for m in mention_hits if m.start == end]
                if not nxt:
                    continue
            after = [m for m in mention_hits if m.start >= end]
            if "neg_fwd" in tags and after:
                fwd_spans.append(end)
            elif "neg_bwd" in tags:
                bwd_spans.append(start)
        for m in mention_hits:
            fwd = any(m.start >= e for e in fwd_spans)
            bwd = False
            for s in bwd_spans:
                if m.end <= s:
                    later = [x for x in mention_hits if x.start >= m.end and x.end <= s]
                    gap_end = min([x.start for x in later], default=s)
                    if gap_end - m.end <= 4:
                        bwd = True
            negated = fwd != bwd  # two negations ("not that X does not matter") cancel
            out.append(_Mention(m.target, m.start, negated, m.strength, hedged))
    resets = [h.start for h in hits if h.tag == "reset"]
    if resets and out:
        last = max(resets)
        kept = [mention for mention in out if mention.pos > last]
        if kept:
            out = kept
    return out


def _ground_features(
    tokens: list[str], flags: list[str], asked: AskFeatures, context: ParseContext
) -> Grounding:
    table = _feature_table(asked, context)
    hits = table.match(tokens)
    mentions = _mentions(hits, tokens)
    tags = {h.tag for h in hits}
    feats = asked.features
    k = len(feats)
    # last mention of each feature decides its polarity; strongest kind of mention its weight
    state: dict[str, _Mention] = {}
    for m in sorted(mentions, key=lambda m: m.pos):
        prev = state.get(m.target)
        if prev is None or m.pos >= prev.pos:
            if prev is not None and prev.negated == m.negated:
                m = _Mention(m.target, m.pos, m.negated, max(prev.strength, m.strength), m.hedged)
            state[m.target] = m
    positive = {f for f, m in state.items() if not m.negated}
    negative = {f for f, m in state.items() if m.negated}
    negative_any = bool(negative)
    # weak cue-only mentions don't count when something is named outright
    strong_pos = {f for f in positive if state[f].strength >= 0.85}
    if strong_pos:
        positive = {f for f in positive if f in strong_pos or state[f].strength >= 0.85}
    # a "none" phrase that negated a named feature ("colour doesn't matter") is not "none"
    neg_spans = {(h.start, h.end) for h in hits if h.tag in ("neg_bwd", "neg_fwd")}
    none_cue = any(
        h.tag == "none" and not ((h.start, h.end) in neg_spans and negative_any) for h in hits
    )
    all_cue = "all" in tags and not (
        k > 2
        and any(
            " ".join(tokens[h.start : h.end]) in ("both", "both of them")
            for h in hits
            if h.tag == "all"
        )
    )
    p: dict[str, float] = {}
    unclear = 0.03
    local_flags = list(flags)
    if positive:
        for f in feats:
            if f in positive:
                s = state[f].strength
                p[f] = 0.97 if s >= 0.85 else 0.8
            elif f in negative:
                p[f] = 0.03
            else:
                p[f] = 0.06
        if all_cue and not negative and len(positive) < k and "only" not in tokens:
            for f in feats:
                p[f] = max(p[f], 0.5)
    elif negative:
        if none_cue and not all_cue:
            for f in feats:
                p[f] = 0.04
        else:
            rest = 0.92 if (all_cue or k - len(negative) == 1) else 0.75
            for f in feats:
                p[f] = 0.03 if f in negative else rest
            unclear = 0.08
    elif all_cue and not none_cue:
        for f in feats:
            p[f] = 0.95
    elif none_cue:
        for f in feats:
            p[f] = 0.04
        unclear = 0.06
    else:
        for f in feats:
            p[f] = 0.5
        unclear = 0.85 if "dontknow" in tags or "repeat" in tags else 0.7
        local_flags.append("no-evidence")
    if "injection" in flags:
        unclear = 0.97
    elif "empty" in flags or ("gibberish" in flags and not state):
        unclear = 0.97
    elif "repeat" in tags and not state and not none_cue and not all_cue:
        unclear = 0.9
    cands = candidates(asked)
    logs: list[float] = []
    for c in cands:
        if c is None:
            logs.append(math.log(unclear))
            continue
        total = math.log(1 - unclear)
        for f in feats:
            q = min(max(p[f], 1e-4), 1 - 1e-4)
            total += math.log(q if f in c else 1 - q)
        logs.append(total)
    return Grounding(cands, tuple(logs), tuple(local_flags))


@lru_cache(maxsize=64)
def _confirm_table() -> _Table:
    table = _Table()
    _add_common(table)
    for p in lx.YES_WORDS:
        table.add(p, ("yes", "", 1.0), fuzzy=len(p) >= 4)
    for p in lx.NO_WORDS:
        table.add(p, ("no", "", 1.0), fuzzy=len(p) >= 4)
    for p in lx.UNSURE_WORDS:
        table.add(p, ("unsure", "", 1.0), fuzzy=len(p) >= 5)
    for p in (
        "not wrong",
        "not incorrect",
        "not false",
        "cannot argue",
        "i would say so",
        "i think so",
        "i guess so",
        "i suppose so",
        "i believe so",
        "think so",
        "guess so",
        "probably",
        "most likely",
        "likely",
        "very likely",
        "yes definitely",
        "that is right",
        "that is true",
        "yes they do",
        "yes it does",
        "i would think so",
        "pretty much",
        "mostly yes",
        "generally",
        "usually",
        "yes mostly",
    ):
        table.add(p, ("yes", "", 1.0))
    for p in (
        "probably not",
        "i think not",
        "i guess not",
        "i suppose not",
        "not likely",
        "unlikely",
        "i do not believe so",
        "i would not",
        "not quite",
        "i do not think",
        "i doubt it",
        "doubt it",
        "no they do not",
        "no it does not",
        "not really no",
        "that is not right",
        "not exactly",
        "hell no",
        "no never",
        "rarely",
    ):
        table.add(p, ("no", "", 1.0))
    for p in (
        "not sure",
        "i am not sure",
        "not really sure",
        "i do not know",
        "do not know",
        "no idea",
        "maybe",
        "maybe not",
        "perhaps",
        "perhaps not",
        "sometimes",
        "yes and no",
        "it depends",
        "depends",
        "not always",
        "not necessarily",
        "kind of",
        "sort of",
        "i do not really know",
        "not certain",
        "i can not say",
        "i cannot say",
        "can not remember",
        "i do not remember",
        "50 50",
        "fifty fifty",
        "both",
        "either",
        "i do not mind",
        "do not mind",
        "whatever",
        "no preference",
        "do not care",
        "i do not care",
        "could go either way",
    ):
        table.add(p, ("unsure", "", 1.0))
    for concept, words in lx.SPATIAL_SYNONYMS.items():
        for w in words:
            table.add(w, ("space", concept, 1.0))
    return table


def _spatial_concepts(tokens: Sequence[str]) -> set[str]:
    table = _spatial_table()
    return {h.target for h in table.match(tokens) if h.tag == "space"}


@lru_cache(maxsize=1)
def _spatial_table() -> _Table:
    table = _Table()
    for concept, words in lx.SPATIAL_SYNONYMS.items():
        for w in words:
            table.add(w, ("space", concept, 1.0), fuzzy=True)
    return table


_OPPOSITE = {pair for a, b in lx.SPATIAL_OPPOSITES for pair in ((a, b), (b, a))}


def _ground_confirm(
    tokens: list[str], flags: list[str], asked: AskConfirm, context: ParseContext
) -> Grounding:
    hits = _confirm_table().match(tokens)
    resets = [h.start for h in hits if h.tag == "reset"]
    if resets:
        last = max(resets)
        later = [h for h in hits if h.start > last and h.tag in ("yes", "no", "unsure")]
        if later:
            hits = [h for h in hits if h.start > last]
    score = {"yes": 0.0, "no": 0.0, "unsure": 0.0}
    first = True
    for h in hits:
        if h.tag in score:
            score[h.tag] += 1.5 if first else 1.0
            first = False
        elif h.tag == "dontknow":
            score["unsure"] += 1.5 if first else 1.0
            first = False
    # spatial disagreement with the question ("they go on the bottom" to "...the top rack?")
    q_space = _spatial_concepts(normalise(asked.text))
    a_space = {h.target for h in hits if h.tag == "space"}
    if a_space and q_space:
        conflict = any((a, q) in _OPPOSITE for a in a_space for q in q_space) and not (
            a_space & q_space
        )
        if conflict:
            score["no"] += 1.2
        elif a_space <= q_space and score["no"] == 0:
            score["yes"] += 0.6
    # a location label of the domain, other than the one asked about
    if context.locations and score["yes"] + score["no"] + score["unsure"] == 0:
        q_text = " " + " ".join(normalise(asked.text)) + " "
        a_text = " " + " ".join(tokens) + " "
        for _, label in context.locations:
            lab = " " + " ".join(_phrase(label)) + " "
            if lab.strip() and lab in a_text and lab not in q_text:
                score["no"] += 1.0
    evidence = sum(score.values())
    local_flags = list(flags)
    logits = {label: 2.5 * s for label, s in score.items()}
    if evidence == 0:
        unclear_logit = 2.0
        local_flags.append("no-evidence")
    else:
        unclear_logit = -2.0
    if "injection" in flags or "empty" in flags:
        unclear_logit = 12.0
    elif "gibberish" in flags and evidence < 1.5:
        unclear_logit = 8.0
    if any(h.tag == "repeat" for h in hits) and evidence == 0:
        unclear_logit = 6.0
    cands = candidates(asked)
    raw = [logits[str(c)] if c is not None else unclear_logit for c in cands]
    return Grounding(cands, tuple(_log_softmax(raw)), tuple(local_flags))


@lru_cache(maxsize=256)
def _location_table(asked: AskLocation) -> tuple[_Table, dict[str, dict[str, float]]]:
    """Label words per location (spatial words mapped to concepts), weighted by rarity."""
    table = _Table()
    _add_common(table)
    for p in lx.NEGATION_FORWARD:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in (
        "not in the",
        "not on the",
        "not the",
        "not",
        "never",
        "no",
        "rather than",
        "instead of",
        "away from",
        "anywhere but",
        "except",
    ):
        table.add(p, ("neg_fwd", "", 1.0))
    for p in ("is wrong", "was wrong", "is not right", "no good", "is bad", "is not it"):
        table.add(p, ("neg_bwd", "", 1.0))
    spatial = _spatial_table()
    label_concepts: dict[str, set[str]] = {}
    for loc_id, label in asked.locations:
        words = _phrase(label)
        concepts = {h.target for h in spatial.match(words) if h.tag == "space"}
        for w in words:
            if w == "," or w in lx.STOPWORDS:
                continue
            hit = spatial.phrases.get((w,))
            if not hit:
                stem = w[:-1] if w.endswith("s") and len(w) > 3 else w
                concepts.add(stem)
        label_concepts[loc_id] = concepts
        table.add(_phrase(loc_id), ("id", "id:" + loc_id, 1.0))
    for concept, words in lx.SPATIAL_SYNONYMS.items():
        for w in words:
            table.add(w, ("loc", concept, 1.0), fuzzy=True)
    for concepts in label_concepts.values():
        for c in concepts:
            if c not in lx.SPATIAL_SYNONYMS:
                for variant in _variants(c):
                    table.add((variant,), ("loc", c, 1.0), fuzzy=True)
    n = len(label_concepts)
    df: dict[str, int] = {}
    for concepts in label_concepts.values():
        for c in concepts:
            df[c] = df.get(c, 0) + 1
    weights = {
        loc_id: {c: math.log((n + 1) / (df[c] + 0.5)) for c in concepts}
        for loc_id, concepts in label_concepts.items()
    }
    return table, weights


def _ground_location(tokens: list[str], flags: list[str], asked: AskLocation) -> Grounding:
    table, weights = _location_table(asked)
    hits = table.match(tokens)
    mentions = _mentions(hits, tokens)
    direct = {m.target[3:] for m in mentions if m.target.startswith("id:") and not m.negated}
    neg_direct = {m.target[3:] for m in mentions if m.target.startswith("id:") and m.negated}
    pos_concepts: dict[str, float] = {}
    neg_concepts: set[str] = set()
    for m in sorted(mentions, key=lambda m: m.pos):
        if m.target.startswith("id:"):
            continue
        if m.negated:
            neg_concepts.add(m.target)
            pos_concepts.pop(m.target, None)
        else:
            pos_concepts[m.target] = 1.0
            neg_concepts.discard(m.target)
    scores: dict[str, float] = {}
    for loc_id, _ in asked.locations:
        w = weights[loc_id]
        s = 0.0
        for c, wc in w.items():
            if c in pos_concepts:
                s += wc
            if c in neg_concepts:
                s -= 1.5 * max(wc, 0.3)
        for c in pos_concepts:
            if c not in w and any((c, lc) in _OPPOSITE for lc in w):
                s -= 0.7
        if loc_id in direct:
            s += 1.0
        if loc_id in neg_direct:
            s -= 2.0
        scores[loc_id] = s
    evidence = bool(pos_concepts or direct)
    local_flags = list(flags)
    best = max(scores.values(), default=0.0)
    if not evidence or best <= 0:
        unclear_logit = 1.5 if not neg_concepts else 0.0
        local_flags.append("no-evidence")
    else:
        unclear_logit = -4.0
    if "injection" in flags or "empty" in flags:
        unclear_logit = 14.0
    elif "gibberish" in flags and not evidence:
        unclear_logit = 10.0
    cands = candidates(asked)
    raw = [4.0 * scores[str(c)] if c is not None else unclear_logit for c in cands]
    return Grounding(cands, tuple(_log_softmax(raw)), tuple(local_flags))


# ---------------------------------------------------------------- the language model


def _softmax(logits: Sequence[float]) -> tuple[float, ...]:
    return tuple(math.exp(x) for x in _log_softmax(logits))


def _log_softmax(logits: Sequence[float]) -> list[float]:
    top = max(logits)
    total = math.log(sum(math.exp(x - top) for x in logits)) + top
    return [x - total for x in logits]


def candidate_label(asked: Asked, value: CandidateValue) -> str:
    """The text of a candidate as the model writes it."""
    if value is None:
        return UNCLEAR_LABEL
    if isinstance(asked, AskFeatures):
        ordered = [f for f in asked.features if f in value]
        return ", ".join(_display(f) for f in ordered) if ordered else NONE_LABEL
    if isinstance(asked, AskConfirm):
        return str(value)
    return dict(asked.locations)[str(value)]


def _display(name: str) -> str:
    return name.replace("_", " ")


def _clean_for_prompt(text: str) -> str:
    t = text[:MAX_ANSWER_CHARS].replace("<|", "< |").replace("|>", "| >")
    return " ".join(t.split())


_PREFIX_TEMPLATES: dict[Kind, str] = {
    "features": "parse_features.j2",
    "confirm": "parse_confirm.j2",
    "location": "parse_location.j2",
}
END_OF_TURN = "<|im_end|>"


@lru_cache(maxsize=8)
def _prefix_messages(kind: Kind) -> tuple[tuple[str, str], ...]:
    """The fixed instructions and few-shot turns for one question kind, from its template."""
    text = render(_PREFIX_TEMPLATES[kind])
    messages: list[tuple[str, str]] = []
    role, lines = "", list[str]()
    for line in text.splitlines():
        if line in ("[system]", "[user]", "[assistant]"):
            if role:
                messages.append((role, "\n".join(lines).strip()))
            role, lines = line[1:-1], []
        else:
            lines.append(line)
    if role:
        messages.append((role, "\n".join(lines).strip()))
    return tuple(messages)


def prompt_parts(answer: str, asked: Asked, context: ParseContext) -> tuple[str, str]:
    """(prefix, prompt) for the model: the cached instructions, then this answer's turn."""
    messages = _prefix_messages(asked.kind)
    prefix = chatml(messages, add_generation_prompt=False)
    query = render(
        "parse_query.j2",
        kind=asked.kind,
        object_name=_clean_for_prompt(context.object_name),
        object_features=[(_display(k), v) for k, v in context.object_features],
        features=[_display(f) for f in asked.features] if isinstance(asked, AskFeatures) else [],
        question=_clean_for_prompt(asked.text) if isinstance(asked, AskConfirm) else "",
        locations=[label for _, label in asked.locations] if isinstance(asked, AskLocation) else [],
        answer=_clean_for_prompt(answer),
    ).strip()
    full = chatml((*messages, ("user", query)), add_generation_prompt=True)
    return prefix, full[len(prefix) :]


def lm_log_probs(
    model: LanguageModel, answer: str, asked: Asked, context: ParseContext
) -> tuple[float, ...]:
    """The model's normalised log-probability of each candidate's label (ended by end-of-turn)."""
    prefix, prompt = prompt_parts(answer, asked, context)
    labels = [candidate_label(asked, c) + END_OF_TURN for c in candidates(asked)]
    scores = model.score(prefix, prompt, labels)
    if len(scores) != len(labels) or not all(math.isfinite(s) for s in scores):
        raise ParseError(f"the model returned {len(scores)} scores for {len(labels)} candidates")
    return tuple(_log_softmax(scores))


# ---------------------------------------------------------------- calibration


@dataclass(frozen=True, slots=True)
class Calibration:
    """Coefficients of the combination, per question kind: (w_ground, w_lm, b_unclear, b_none).

    score(c) = w_ground * log P_ground(c) + w_lm * log P_lm(c) + b_unclear [c unclear]
               + b_none [c is the empty feature set]

    The model is consulted only when grounding found no evidence or its top candidate has
    probability below `gate`.
    """

    features: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    confirm: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    location: tuple[float, float, float, float] = (1.0, 0.3, 0.0, 0.0)
    gate: float = 0.8
    provenance: tuple[tuple[str, str], ...] = ()

    def for_kind(self, kind: Kind) -> tuple[float, float, float, float]:
        return {"features": self.features, "confirm": self.confirm, "location": self.location}[kind]

    def to_json(self) -> dict[str, Any]:
        return {
            "features": list(self.features),
            "confirm": list(self.confirm),
            "location": list(self.location),
            "gate": self.gate,
            "provenance": dict(self.provenance),
        }


CALIBRATION_FILE = "parse_calibration.json"


def load_calibration(data: Mapping[str, Any] | None = None) -> Calibration:
    """The shipped coefficients (dialogue/adapters/parse_calibration.json), or from `data`."""
    if data is None:
        path = resources.files("dialogue") / "adapters" / CALIBRATION_FILE
        if not path.is_file():
            return Calibration()
        data = json.loads(path.read_text(encoding="utf-8"))
    values: dict[str, tuple[float, float, float, float]] = {}
    for kind in ("features", "confirm", "location"):
        raw = data.get(kind)
        if (
            not isinstance(raw, list)
            or len(raw) != 4
            or not all(isinstance(x, int | float) and math.isfinite(x) for x in raw)
        ):
            raise ParseError(
                f"calibration {kind!r} must be a list of 4 finite numbers, got {raw!r}"
            )
        a, b, c, d = (float(x) for x in raw)
        values[kind] = (a, b, c, d)
    gate = data.get("gate", 0.8)
    if not isinstance(gate, int | float) or not 0 <= gate <= 1:
        raise ParseError(f"calibration 'gate' must be a number in [0, 1], got {gate!r}")
    prov = data.get("provenance", {})
    provenance = tuple((str(k), str(v)) for k, v in prov.items()) if isinstance(prov, dict) else ()
    return Calibration(
        values["features"], values["confirm"], values["location"], float(gate), provenance
    )


def combine(
    asked: Asked,
    grounding: Sequence[float],
    lm: Sequence[float] | None,
    coefficients: tuple[float, float, float, float],
) -> list[float]:
    """The calibrated combination, as normalised log-probabilities over `candidates(asked)`."""
    w_g, w_lm, b_unclear, b_none = coefficients
    cands = candidates(asked)
    logits = []
    for i, c in enumerate(cands):
        x = w_g * grounding[i]
        if lm is not None:
            x += w_lm * lm[i]
        if c is None:
            x += b_unclear
        elif c == ():
            x += b_none
        logits.append(x)
    return _log_softmax(logits)


# ---------------------------------------------------------------- parsers


class AnswerParser(Protocol):
    """Anything that reads an answer into the closed set (the parsers here and the baselines)."""

    name: str

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer: ...


class GroundedParser:
    """Grounding alone: no model, deterministic, fast."""

    name = "grounded"

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        g = ground(answer, asked, context)
        return make_parsed(asked, g.probs)


class LMParser:
    """Grounding combined with the model's candidate log-likelihoods (mode 'combined'), or the
    model's few-shot scores alone (mode 'lm-only', for comparison).

    Attempts to instruct the model never reach a reading other than "unclear": grounding flags
    them and the combination keeps that verdict regardless of the model.
    """

    def __init__(
        self,
        model: LanguageModel,
        calibration: Calibration | None = None,
        mode: Literal["combined", "lm-only"] = "combined",
        gate: float | None = None,
    ) -> None:
        if mode not in ("combined", "lm-only"):
            raise ParseError(f"mode must be 'combined' or 'lm-only', got {mode!r}")
        self.model = model
        self.calibration = calibration if calibration is not None else load_calibration()
        self.mode = mode
        self.gate = self.calibration.gate if gate is None else gate
        if not 0.0 <= self.gate <= 1.0:
            raise ParseError(f"gate must lie in [0, 1], got {self.gate}")
        self.name = "lm" if mode == "combined" else "lm-only"

    def needs_model(self, grounding: Grounding) -> bool:
        """Whether the combination consults the model: grounding found nothing or is unsure."""
        if "injection" in grounding.flags or "empty" in grounding.flags:
            return False
        return "no-evidence" in grounding.flags or max(grounding.probs) < self.gate

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        g = ground(answer, asked, context)
        if self.mode == "lm-only":
            lm = lm_log_probs(self.model, answer, asked, context)
            return make_parsed(asked, [math.exp(x) for x in lm])
        if not self.needs_model(g):
            return make_parsed(asked, g.probs)
        lm = lm_log_probs(self.model, answer, asked, context)
        logs = combine(asked, g.log_probs, lm, self.calibration.for_kind(asked.kind))
        return make_parsed(asked, [math.exp(x) for x in logs])

    def features(
        self, answer: str, asked: Asked, context: ParseContext
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(grounding, model) normalised log-probabilities: the inputs of the combination."""
        g = ground(answer, asked, context)
        return g.log_probs, lm_log_probs(self.model, answer, asked, context)


def parse_answer(
    answer: str,
    asked: Asked,
    context: ParseContext,
    model: LanguageModel | None = None,
    calibration: Calibration | None = None,
) -> ParsedAnswer:
    """Parse one answer: with the model when given, else by grounding alone."""
    if model is None:
        return GroundedParser().parse(answer, asked, context)
    return LMParser(model, calibration).parse(answer, asked, context)
