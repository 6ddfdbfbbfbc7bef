"""What was asked: the parser's view of a question, and what it may know about the object."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from dialogue._errors import DialogueError
from inference.domain import Domain, DomainObject
from inference.evidence import FeatureQuestion, LocationQuestion, Question, StateQuestion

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
