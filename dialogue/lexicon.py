"""The vocabulary as data: `dialogue/lexicon.toml`, loaded once and validated.

The parser (`dialogue.parsing`) reads answers with it and the phrasing (`dialogue.phrasing`) checks
questions with it. Loading checks the file's shape, not its sense: every key is known, every list
holds non-empty strings, no list holds an entry twice, and every reference (a spatial opposite,
an overlap group) names something the file defines. A problem raises `LexiconError` naming the
key and the entry. Conflicts between entries (a phrase meaning two things) are found by
`tests/dialogue/parsing/test_lexicon.py`, which normalises phrases the way the parser does.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from types import MappingProxyType
from typing import Any

from dialogue._errors import DialogueError

__all__ = ["LEXICON_FILE", "Lexicon", "LexiconError", "lexicon", "load_lexicon"]

LEXICON_FILE = "lexicon.toml"

Phrases = tuple[str, ...]


class LexiconError(DialogueError):
    """The vocabulary file is malformed; the message names the key and the entry."""


@dataclass(frozen=True, slots=True)
class Lexicon:
    """Every list of the vocabulary file, by what it is for (see the file for each one's role)."""

    # feature concepts
    concept_names: Mapping[str, Phrases]
    concept_cues: Mapping[str, Phrases]
    name_to_concept: Mapping[str, str]
    value_synonyms: Mapping[str, Phrases]
    # every answer
    clause_breaks: Phrases
    self_correction: Phrases
    hedges: Phrases
    repeat_requests: Phrases
    dont_know_more: Phrases
    intensifiers: Phrases
    negation_forward: Phrases
    negation_backward: Phrases
    non_negating_after_not: Phrases
    first_word_interjections: Phrases
    # answers to feature questions
    feature_negation_forward_more: Phrases
    feature_negation_backward_more: Phrases
    none_cues: Phrases
    none_more: Phrases
    all_cues: Phrases
    all_except_more: Phrases
    all_more: Phrases
    value_articles: Phrases
    # yes / no / unsure
    yes_words: Phrases
    no_words: Phrases
    unsure_words: Phrases
    yes_more: Phrases
    no_more: Phrases
    unsure_more: Phrases
    # answers to location questions
    location_negation_forward_more: Phrases
    location_negation_backward_more: Phrases
    # spatial words
    spatial_synonyms: Mapping[str, Phrases]
    spatial_opposites: tuple[tuple[str, str], ...]
    ordinals: Mapping[str, int]
    # unreadable answers
    injection_strong: Phrases
    injection_cues: Phrases
    # word lists
    common_words: frozenset[str]
    ambiguous_value_words: frozenset[str]
    stopwords: frozenset[str]
    # phrasing questions
    container_words: frozenset[str]
    place_prepositions: frozenset[str]
    noun_features: frozenset[str]
    feature_display: Mapping[str, str]
    feature_words: Mapping[str, Phrases]
    # deliberate overlaps: group name -> groups of names that may share a phrase
    overlaps: Mapping[str, tuple[Phrases, ...]]


# section -> the keys it must hold (the concepts and value synonyms are open tables)
_SHAPE: dict[str, tuple[str, ...]] = {
    "concepts": (),
    "value_synonyms": (),
    "clauses": (
        "breaks",
        "self_correction",
        "hedges",
        "repeat_requests",
        "dont_know_more",
        "intensifiers",
    ),
    "negation": ("forward", "backward", "not_negating_after_not", "first_word_interjections"),
    "features": (
        "negation_forward_more",
        "negation_backward_more",
        "none",
        "none_more",
        "all",
        "all_except_more",
        "all_more",
        "value_articles",
    ),
    "confirm": ("yes", "no", "unsure", "yes_more", "no_more", "unsure_more"),
    "location": ("negation_forward_more", "negation_backward_more"),
    "spatial": ("opposites", "words", "ordinals"),
    "unreadable": ("injection_strong", "injection_cues"),
    "words": ("common", "ambiguous_values", "stopwords"),
    "phrasing": (
        "container_words",
        "place_prepositions",
        "noun_features",
        "feature_display",
        "feature_words",
    ),
    "overlaps": ("concepts", "values", "feature_words"),
}
_CONCEPT_KEYS = ("names", "cues", "features")


class _Reader:
    """Typed access to the parsed TOML, with errors that say where the bad entry is."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, problem: str) -> LexiconError:
        return LexiconError(f"{self.source}: {where}: {problem}")

    def table(self, value: object, where: str, keys: tuple[str, ...] = ()) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a table, got {type(value).__name__}")
        if keys:
            unknown = sorted(set(value) - set(keys))
            if unknown:
                raise self.fail(where, f"unknown key {unknown[0]!r}; expected one of {list(keys)}")
            missing = [k for k in keys if k not in value]
            if missing:
                raise self.fail(where, f"missing key {missing[0]!r}")
        return value

    def phrases(self, value: object, where: str) -> Phrases:
        if not isinstance(value, list):
            raise self.fail(where, f"must be a list of phrases, got {type(value).__name__}")
        seen: dict[str, int] = {}
        for i, entry in enumerate(value):
            if not isinstance(entry, str) or not entry.strip():
                raise self.fail(f"{where}[{i}]", f"must be a non-empty string, got {entry!r}")
            if entry != entry.strip() or entry != entry.lower():
                raise self.fail(f"{where}[{i}]", f"must be lower case and trimmed, got {entry!r}")
            if entry in seen:
                raise self.fail(
                    f"{where}[{i}]", f"{entry!r} is listed twice (first at [{seen[entry]}])"
                )
            seen[entry] = i
        return tuple(value)

    def phrase_table(self, value: object, where: str) -> Mapping[str, Phrases]:
        table = self.table(value, where)
        return MappingProxyType(
            {key: self.phrases(items, f"{where}.{key}") for key, items in table.items()}
        )


def load_lexicon(text: str | None = None, source: str = LEXICON_FILE) -> Lexicon:
    """The vocabulary in `text` (TOML), or the shipped file; raises `LexiconError` if malformed."""
    if text is None:
        text = (resources.files("dialogue") / LEXICON_FILE).read_text(encoding="utf-8")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LexiconError(f"{source}: not valid TOML: {exc}") from exc
    r = _Reader(source)
    top = r.table(raw, "the file", tuple(_SHAPE))
    sec = {name: r.table(top[name], f"[{name}]", keys) for name, keys in _SHAPE.items()}

    concept_names: dict[str, Phrases] = {}
    concept_cues: dict[str, Phrases] = {}
    name_to_concept: dict[str, str] = {}
    for concept, body in sec["concepts"].items():
        where = f"[concepts.{concept}]"
        entry = r.table(body, where)
        unknown = sorted(set(entry) - set(_CONCEPT_KEYS))
        if unknown:
            expected = list(_CONCEPT_KEYS)
            raise r.fail(where, f"unknown key {unknown[0]!r}; expected one of {expected}")
        if "names" not in entry:
            raise r.fail(where, "missing key 'names'")
        concept_names[concept] = r.phrases(entry["names"], f"{where} names")
        if "cues" in entry:
            concept_cues[concept] = r.phrases(entry["cues"], f"{where} cues")
        for i, name in enumerate(r.phrases(entry.get("features", []), f"{where} features")):
            if name in name_to_concept:
                raise r.fail(
                    f"{where} features[{i}]",
                    f"{name!r} already means the concept {name_to_concept[name]!r}",
                )
            name_to_concept[name] = concept

    def phrases(section: str, key: str) -> Phrases:
        return r.phrases(sec[section][key], f"[{section}] {key}")

    def words(section: str, key: str) -> frozenset[str]:
        return frozenset(phrases(section, key))

    spatial = sec["spatial"]
    spatial_synonyms = r.phrase_table(spatial["words"], "[spatial.words]")
    opposites: list[tuple[str, str]] = []
    if not isinstance(spatial["opposites"], list):
        raise r.fail("[spatial] opposites", "must be a list of pairs")
    for i, pair in enumerate(spatial["opposites"]):
        where = f"[spatial] opposites[{i}]"
        if not (isinstance(pair, list) and len(pair) == 2):
            raise r.fail(where, f"must be a pair of spatial concepts, got {pair!r}")
        for concept in pair:
            if concept not in spatial_synonyms:
                raise r.fail(where, f"{concept!r} is not a spatial concept of [spatial.words]")
        opposites.append((pair[0], pair[1]))
    ordinals = r.table(spatial["ordinals"], "[spatial.ordinals]")
    for word, number in ordinals.items():
        if not isinstance(number, int) or isinstance(number, bool):
            raise r.fail(f"[spatial.ordinals] {word}", f"must be an integer, got {number!r}")

    phrasing = sec["phrasing"]
    display = r.table(phrasing["feature_display"], "[phrasing.feature_display]")
    for feature, shown in display.items():
        if not isinstance(shown, str) or not shown.strip():
            where = f"[phrasing.feature_display] {feature}"
            raise r.fail(where, f"must be a non-empty string, got {shown!r}")
    feature_words = r.phrase_table(phrasing["feature_words"], "[phrasing.feature_words]")
    value_synonyms = r.phrase_table(sec["value_synonyms"], "[value_synonyms]")

    # An overlap group names things the file defines (a value may come from any domain).
    known = {"concepts": set(concept_names), "feature_words": set(feature_words)}
    overlaps: dict[str, tuple[Phrases, ...]] = {}
    for kind, groups in sec["overlaps"].items():
        where = f"[overlaps] {kind}"
        if not isinstance(groups, list):
            raise r.fail(where, "must be a list of groups")
        parsed: list[Phrases] = []
        for i, group in enumerate(groups):
            members = r.phrases(group, f"{where}[{i}]")
            if len(members) < 2:
                raise r.fail(f"{where}[{i}]", f"a group needs two or more members, got {group!r}")
            for member in members:
                if kind in known and member not in known[kind]:
                    raise r.fail(f"{where}[{i}]", f"{member!r} is not defined in the file")
            parsed.append(members)
        overlaps[kind] = tuple(parsed)

    return Lexicon(
        concept_names=MappingProxyType(concept_names),
        concept_cues=MappingProxyType(concept_cues),
        name_to_concept=MappingProxyType(name_to_concept),
        value_synonyms=value_synonyms,
        clause_breaks=phrases("clauses", "breaks"),
        self_correction=phrases("clauses", "self_correction"),
        hedges=phrases("clauses", "hedges"),
        repeat_requests=phrases("clauses", "repeat_requests"),
        dont_know_more=phrases("clauses", "dont_know_more"),
        intensifiers=phrases("clauses", "intensifiers"),
        negation_forward=phrases("negation", "forward"),
        negation_backward=phrases("negation", "backward"),
        non_negating_after_not=phrases("negation", "not_negating_after_not"),
        first_word_interjections=phrases("negation", "first_word_interjections"),
        feature_negation_forward_more=phrases("features", "negation_forward_more"),
        feature_negation_backward_more=phrases("features", "negation_backward_more"),
        none_cues=phrases("features", "none"),
        none_more=phrases("features", "none_more"),
        all_cues=phrases("features", "all"),
        all_except_more=phrases("features", "all_except_more"),
        all_more=phrases("features", "all_more"),
        value_articles=phrases("features", "value_articles"),
        yes_words=phrases("confirm", "yes"),
        no_words=phrases("confirm", "no"),
        unsure_words=phrases("confirm", "unsure"),
        yes_more=phrases("confirm", "yes_more"),
        no_more=phrases("confirm", "no_more"),
        unsure_more=phrases("confirm", "unsure_more"),
        location_negation_forward_more=phrases("location", "negation_forward_more"),
        location_negation_backward_more=phrases("location", "negation_backward_more"),
        spatial_synonyms=spatial_synonyms,
        spatial_opposites=tuple(opposites),
        ordinals=MappingProxyType(dict(ordinals)),
        injection_strong=phrases("unreadable", "injection_strong"),
        injection_cues=phrases("unreadable", "injection_cues"),
        common_words=words("words", "common"),
        ambiguous_value_words=words("words", "ambiguous_values"),
        stopwords=words("words", "stopwords"),
        container_words=words("phrasing", "container_words"),
        place_prepositions=words("phrasing", "place_prepositions"),
        noun_features=words("phrasing", "noun_features"),
        feature_display=MappingProxyType(dict(display)),
        feature_words=feature_words,
        overlaps=MappingProxyType(overlaps),
    )


@cache
def lexicon() -> Lexicon:
    """The shipped vocabulary, read and validated once per process."""
    return load_lexicon()
