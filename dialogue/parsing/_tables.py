"""Phrase tables: the lexicon's phrases, tagged, matched against normalised tokens."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

from rapidfuzz import process
from rapidfuzz.distance import OSA

from dialogue.lexicon import lexicon
from dialogue.parsing._asked import AskFeatures, AskLocation, ParseContext
from dialogue.parsing._normalise import _close, _phrase, _variants

Tag = str
# (tag, target, strength); target is a feature name, a location id, a spatial concept or "".
Entry = tuple[Tag, str, float]

_LEX = lexicon()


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
                if len(words) == 1 or word not in _LEX.stopwords:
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
        if token == "," or (token,) in self.phrases or token in _LEX.common_words:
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
    for p in _LEX.clause_breaks:
        table.add(p, ("break", "", 1.0))
    for p in _LEX.self_correction:
        table.add(p, ("reset", "", 1.0))
    for p in _LEX.hedges:
        table.add(p, ("hedge", "", 1.0))
    for p in _LEX.repeat_requests:
        table.add(p, ("repeat", "", 1.0))
    for p in _LEX.dont_know_more:
        table.add(p, ("dontknow", "", 1.0), fuzzy=True)
    for p in _LEX.intensifiers:
        table.add(p, ("filler", "", 1.0))


def concepts_of(feature: str) -> list[str]:
    """The lexicon concepts a feature name means ("item_colour" -> colour), by it or its words."""
    name = " ".join(_phrase(feature.replace("_", " ")))
    found: list[str] = []
    for candidate in (name, *name.split()):
        concept = _LEX.name_to_concept.get(candidate)
        if concept is None and candidate in _LEX.concept_names:
            concept = candidate
        if concept is not None and concept not in found:
            found.append(concept)
    return found


@lru_cache(maxsize=256)
def _feature_table(asked: AskFeatures, context: ParseContext) -> _Table:
    table = _Table()
    _add_common(table)
    for p in _LEX.negation_forward:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in _LEX.feature_negation_forward_more:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in _LEX.negation_backward:
        table.add(p, ("neg_bwd", "", 1.0))
    for p in _LEX.feature_negation_backward_more:
        table.add(p, ("neg_bwd", "", 1.0))
    for p in _LEX.none_cues:
        table.add(p, ("none", "", 1.0), fuzzy=True)
    for p in _LEX.none_more:
        table.add(p, ("none", "", 1.0), fuzzy=True)
    for p in _LEX.all_cues:
        table.add(p, ("all", "", 1.0), fuzzy=True)
    for p in _LEX.all_except_more:
        table.add(p, ("all", "", 1.0))
        table.add(p, ("neg_fwd", "", 1.0))
    for p in _LEX.all_more:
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
            for syn in _LEX.concept_names.get(concept, ()):
                table.add(syn, ("syn", fname, 0.9), fuzzy=True)
            for cue in _LEX.concept_cues.get(concept, ()):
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
                if word in _LEX.ambiguous_value_words:
                    # "can", "light": only with an article before them ("a can").
                    for det in _LEX.value_articles:
                        table.add((det, word), entry)
                    table.add((word + "s",), entry)
                else:
                    for variant in _variants(word):
                        table.add((variant,), entry, fuzzy=word not in _LEX.common_words)
            else:
                table.add(vwords, entry)
                for word in vwords:
                    if word not in _LEX.common_words and word not in _LEX.stopwords:
                        table.add((word,), ("value", fname, strength * 0.9), fuzzy=True)
            for syn in _LEX.value_synonyms.get(value, ()):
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
    for p in _LEX.yes_words:
        table.add(p, ("yes", "", 1.0), fuzzy=len(p) >= 4)
    for p in _LEX.no_words:
        table.add(p, ("no", "", 1.0), fuzzy=len(p) >= 4)
    for p in _LEX.unsure_words:
        table.add(p, ("unsure", "", 1.0), fuzzy=len(p) >= 5)
    for p in _LEX.yes_more:
        table.add(p, ("yes", "", 1.0))
    for p in _LEX.no_more:
        table.add(p, ("no", "", 1.0))
    for p in _LEX.unsure_more:
        table.add(p, ("unsure", "", 1.0))
    for concept, words in _LEX.spatial_synonyms.items():
        for w in words:
            table.add(w, ("space", concept, 1.0))
    return table


def _spatial_concepts(tokens: Sequence[str]) -> set[str]:
    table = _spatial_table()
    return {h.target for h in table.match(tokens) if h.tag == "space"}


@lru_cache(maxsize=1)
def _spatial_table() -> _Table:
    table = _Table()
    for concept, words in _LEX.spatial_synonyms.items():
        for w in words:
            table.add(w, ("space", concept, 1.0), fuzzy=True)
    return table


_OPPOSITE = {pair for a, b in _LEX.spatial_opposites for pair in ((a, b), (b, a))}


@lru_cache(maxsize=256)
def _location_table(asked: AskLocation) -> tuple[_Table, dict[str, dict[str, float]]]:
    """Label words per location (spatial words mapped to concepts), weighted by rarity."""
    table = _Table()
    _add_common(table)
    for p in _LEX.negation_forward:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in _LEX.location_negation_forward_more:
        table.add(p, ("neg_fwd", "", 1.0))
    for p in _LEX.location_negation_backward_more:
        table.add(p, ("neg_bwd", "", 1.0))
    spatial = _spatial_table()
    label_concepts: dict[str, set[str]] = {}
    for loc_id, label in asked.locations:
        words = _phrase(label)
        concepts = {h.target for h in spatial.match(words) if h.tag == "space"}
        for w in words:
            if w == "," or w in _LEX.stopwords:
                continue
            hit = spatial.phrases.get((w,))
            if not hit:
                stem = w[:-1] if w.endswith("s") and len(w) > 3 else w
                concepts.add(stem)
        label_concepts[loc_id] = concepts
        table.add(_phrase(loc_id), ("id", "id:" + loc_id, 1.0))
    for concept, words in _LEX.spatial_synonyms.items():
        for w in words:
            table.add(w, ("loc", concept, 1.0), fuzzy=True)
    for concepts in label_concepts.values():
        for c in sorted(concepts):  # a fixed order (see `_variants`)
            if c not in _LEX.spatial_synonyms:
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
