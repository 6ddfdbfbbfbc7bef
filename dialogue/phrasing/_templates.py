"""The deterministic template: a plain wording of every question, and the re-ask."""

from __future__ import annotations

from collections.abc import Sequence

from dialogue._errors import DialogueError
from dialogue.lexicon import lexicon
from dialogue.phrasing._places import place_phrase, places_list, spoken_list, target_phrase
from inference.domain import Domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    Question,
    StateQuestion,
)

_LEX = lexicon()


class PhrasingError(DialogueError):
    """A question does not fit the domain it is to be phrased for, or a prompt is malformed."""


def template_text(question: Question, domain: Domain) -> str:
    """A deterministic wording of `question`, using location and group labels, never ids."""
    if isinstance(question, FeatureQuestion):
        if not question.features:
            raise PhrasingError(f"feature question about {question.object!r} offers no features")
        _check_features(question.features, domain)
        names = [feature_display(f) for f in question.features]
        they = _plural_name(question.object)
        if len(names) == 1:
            return (
                f"Did the {names[0]} of the {question.object} matter for where "
                f"{'they go' if they else 'it goes'}?"
            )
        return (
            f"Which mattered for where the {question.object} {'go' if they else 'goes'}: "
            f"{'their' if they else 'its'} {spoken_list(names, 'or')}?"
        )
    if isinstance(question, HypothesisQuestion):
        _check_locations(question.locations, domain)
        where = target_phrase(question.target, domain)
        if not question.condition:
            return f"Does everything go {where}?"
        return f"Do {_items_phrase(question.condition, domain)} go {where}?"
    if isinstance(question, StateQuestion):
        _location_label(question.location, domain)
        verb = "Are" if _plural_name(question.object) else "Is"
        where = place_phrase(domain, question.location)
        return f"{verb} the {question.object} placed correctly {where}?"
    return f"Where should the {question.object} go?"


def reask_text(question: Question, domain: Domain) -> str:
    """The question again, for when an answer could not be read, with how to answer it."""
    sorry = "Sorry, I didn't catch that."
    text = template_text(question, domain)
    if isinstance(question, FeatureQuestion):
        if len(question.features) == 1:  # a yes/no question
            return f"{sorry} {text} Please say yes, no or not sure."
        return f"{sorry} {text} You can name more than one."
    if isinstance(question, HypothesisQuestion | StateQuestion):
        return f"{sorry} {text} Please say yes, no or not sure."
    return f"{sorry} {text} The places are: {places_list(domain)}."


# Features whose values are nouns: "white shirts", not "white shirt items".
_NOUN_FEATURES = _LEX.noun_features
_SIZE_FEATURES = frozenset({"size"})
# How a feature is named in a question when its bare name reads badly ("its garment").
FEATURE_DISPLAY = _LEX.feature_display


def feature_display(feature: str) -> str:
    """A feature's name as a question says it: the lexicon's display name, or the name with its
    underscores as spaces ("spice level" for `spice_level`)."""
    return FEATURE_DISPLAY.get(feature, feature.replace("_", " "))


def possessive(name: str) -> str:
    """The owner form of an object's name: "mug's", "socks'", and for "bottle of antibiotics"
    "bottle's", on the head noun, never "bottle of antibiotics's"."""
    words = name.split()
    owner = " ".join(words[: words.index("of")]) if "of" in words[1:] else name
    return f"{owner}'" if _plural_name(owner) else f"{owner}'s"


def _plural_name(name: str) -> bool:
    """Whether an object's name is plural ('black denim trousers', not 'small can of beans')."""
    words = name.lower().split()
    return "of" not in words and words[-1].endswith("s") and not words[-1].endswith("ss")


def _items_phrase(condition: Sequence[tuple[str, str]], domain: Domain) -> str:
    order = {name: i for i, name in enumerate(domain.feature_names)}
    for feature, _ in condition:
        if feature not in order:
            raise PhrasingError(
                f"unknown feature {feature!r}; features are {list(domain.feature_names)}"
            )
    # Size comes first in English ("small spice jars"), then the domain's order.
    ordered = sorted(condition, key=lambda pair: (pair[0] not in _SIZE_FEATURES, order[pair[0]]))
    nouns = [value for feature, value in ordered if feature in _NOUN_FEATURES]
    adjectives = [value for feature, value in ordered if feature not in _NOUN_FEATURES]
    head = " ".join(_plural(noun) for noun in nouns[-1:]) if nouns else "items"
    return " ".join([*adjectives, *nouns[:-1], head])


def _plural(noun: str) -> str:
    if noun.endswith(("ss", "sh", "ch", "x", "z")):
        return noun + "es"
    if noun.endswith("s"):
        return noun  # already plural: trousers, socks
    if len(noun) > 1 and noun.endswith("y") and noun[-2] not in "aeiou":
        return noun[:-1] + "ies"
    return noun + "s"


def _location_label(location_id: str, domain: Domain) -> str:
    try:
        return domain.location(location_id).label
    except KeyError:
        raise PhrasingError(
            f"unknown location {location_id!r}; locations are {list(domain.location_ids)}"
        ) from None


def _check_locations(location_ids: Sequence[str], domain: Domain) -> None:
    for location_id in location_ids:
        _location_label(location_id, domain)


def _check_features(features: Sequence[str], domain: Domain) -> None:
    for feature in features:
        if feature not in domain.feature_names:
            raise PhrasingError(
                f"unknown feature {feature!r}; features are {list(domain.feature_names)}"
            )
