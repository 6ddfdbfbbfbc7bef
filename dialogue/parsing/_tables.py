"""Phrase tables: the lexicon's phrases, tagged, matched against normalised tokens."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

from dialogue import lexicon as lx
from dialogue.parsing._asked import AskFeatures, AskLocation, ParseContext
from dialogue.parsing._normalise import _close, _osa, _phrase, _variants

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


@lru_cache(maxsize=4096)
def _correct_cached(token: str, vocabulary: tuple[str, ...]) -> str:
    best, best_d = token, 99
    for word in vocabulary:
        if abs(len(word) - len(token)) <= 2 and _close(token, word):
            d = _osa(token, word)
            if d < best_d:
                best, best_d = word, d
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


def concepts_of(feature: str) -> list[str]:
    """The lexicon concepts a feature name means ("item_colour" -> colour), by it or its words."""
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
        for concept in concepts_of(fname):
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
