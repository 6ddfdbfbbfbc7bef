"""The closed output type: every reading a question allows, and `ParsedAnswer` over them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import combinations
from typing import Any

from pydantic import BaseModel, ConfigDict, model_validator

from dialogue.parsing._asked import (
    PROBABILITY_FLOOR,
    AskConfirm,
    Asked,
    AskFeatures,
    CandidateValue,
    Kind,
    ParseError,
)
from inference.evidence import (
    YES_NO_VALUES,
    Answer,
    AnswerValue,
    FeatureQuestion,
    LocationQuestion,
    Question,
)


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


def _softmax(logits: Sequence[float]) -> tuple[float, ...]:
    return tuple(math.exp(x) for x in _log_softmax(logits))


def _log_softmax(logits: Sequence[float]) -> list[float]:
    top = max(logits)
    total = math.log(sum(math.exp(x - top) for x in logits)) + top
    return [x - total for x in logits]
