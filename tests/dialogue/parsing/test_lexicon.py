"""The vocabulary file: it loads, malformed files fail naming the bad entry, and no two entries
conflict (the checker below is shown to find each kind of conflict it looks for)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import fields
from itertools import combinations

import pytest

from dialogue.lexicon import Lexicon, LexiconError, lexicon, load_lexicon
from dialogue.parsing import normalise
from tests.paths import ROOT

SHIPPED = (ROOT / "dialogue" / "lexicon.toml").read_text(encoding="utf-8")


def _norm(phrase: str) -> str:
    return " ".join(normalise(phrase))


def _phrase_lists(lex: Lexicon) -> Iterable[tuple[str, tuple[str, ...]]]:
    """Every list of phrases the parser normalises, named as the file names it."""
    for f in fields(lex):
        value = getattr(lex, f.name)
        if isinstance(value, tuple) and all(isinstance(x, str) for x in value):
            yield f.name, value
    for name in ("concept_names", "concept_cues", "value_synonyms", "spatial_synonyms"):
        table: Mapping[str, tuple[str, ...]] = getattr(lex, name)
        for key, items in table.items():
            yield f"{name}.{key}", items


def _allowed_pairs(groups: Iterable[tuple[str, ...]]) -> set[frozenset[str]]:
    return {frozenset(pair) for group in groups for pair in combinations(group, 2)}


def _shared(owners: Mapping[str, set[str]], allowed: set[frozenset[str]], what: str) -> list[str]:
    out = []
    for phrase, who in sorted(owners.items()):
        if any(frozenset(pair) not in allowed for pair in combinations(sorted(who), 2)):
            out.append(f"{phrase!r} means several {what} {sorted(who)} (not declared overlaps)")
    return out


def conflicts(lex: Lexicon) -> list[str]:
    """Every duplicate or conflicting entry of `lex`, as the parser reads it (normalised)."""
    found: list[str] = []
    # Two entries of one list that the parser reads alike, or one it reads as nothing.
    for where, items in _phrase_lists(lex):
        seen: dict[str, str] = {}
        for phrase in items:
            key = _norm(phrase)
            if not key:
                found.append(f"{where}: {phrase!r} normalises to nothing")
            elif key in seen:
                found.append(f"{where}: {phrase!r} reads as {seen[key]!r}, listed before it")
            seen.setdefault(key, phrase)
    # The same phrase for two concepts (as a name or a cue), two values or two spatial words.
    overlaps = lex.overlaps
    concept_owners: dict[str, set[str]] = {}
    for table in (lex.concept_names, lex.concept_cues):
        for concept, items in table.items():
            for phrase in items:
                concept_owners.setdefault(_norm(phrase), set()).add(concept)
    found += _shared(concept_owners, _allowed_pairs(overlaps["concepts"]), "concepts")
    value_owners: dict[str, set[str]] = {}
    for value, items in lex.value_synonyms.items():
        for phrase in (value, *items):
            value_owners.setdefault(_norm(phrase), set()).add(value)
    found += _shared(value_owners, _allowed_pairs(overlaps["values"]), "values")
    spatial_owners: dict[str, set[str]] = {}
    for concept, items in lex.spatial_synonyms.items():
        for phrase in items:
            spatial_owners.setdefault(_norm(phrase), set()).add(concept)
    found += _shared(spatial_owners, set(), "spatial concepts")
    word_owners: dict[str, set[str]] = {}
    for feature, items in lex.feature_words.items():
        for phrase in (feature, *items):
            word_owners.setdefault(phrase, set()).add(feature)
    found += _shared(word_owners, _allowed_pairs(overlaps["feature_words"]), "features")
    # A feature name that the parser can never look up, or that names another concept.
    allowed = _allowed_pairs(overlaps["concepts"])
    for name, concept in lex.name_to_concept.items():
        if _norm(name.replace("_", " ")) != name:
            found.append(f"feature name {name!r} is never matched: the parser normalises names")
        others = concept_owners.get(name, set()) | ({name} & set(lex.concept_names))
        for other in sorted(others - {concept}):
            if frozenset((other, concept)) not in allowed:
                found.append(f"feature name {name!r} means {concept!r} but names {other!r}")
    # Answers that contradict each other: yes and no, none and all.
    readings = {
        "yes": lex.yes_words + lex.yes_more,
        "no": lex.no_words + lex.no_more,
        "unsure": lex.unsure_words + lex.unsure_more,
    }
    sets = {k: {_norm(p) for p in v} for k, v in readings.items()}
    for a, b in combinations(sets, 2):
        for phrase in sorted(sets[a] & sets[b]):
            found.append(f"{phrase!r} reads as both {a!r} and {b!r}")
    none = {_norm(p) for p in lex.none_cues + lex.none_more}
    every = {_norm(p) for p in lex.all_cues + lex.all_more + lex.all_except_more}
    for phrase in sorted(none & every):
        found.append(f"{phrase!r} reads as both 'none' and 'all'")
    return found


def _with(old: str, new: str, text: str = SHIPPED) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _insert(section: str, key: str, raw: str, text: str = SHIPPED) -> str:
    """`text` with `raw` put first inside the list `key` of `[section]`."""
    start = text.index(f"\n[{section}]\n")
    at = text.index(f"\n{key} = [", start) + len(f"\n{key} = [")
    return text[:at] + raw + text[at:]


def _add(section: str, key: str, *phrases: str) -> str:
    return _insert(section, key, "".join(f'"{p}", ' for p in phrases))


# ---------------------------------------------------------------- the shipped file


def test_the_shipped_lexicon_loads_once() -> None:
    lex = lexicon()
    assert lexicon() is lex
    assert load_lexicon(SHIPPED) == lex
    assert "colour" in lex.concept_names and lex.name_to_concept["hue"] == "colour"
    assert ("top", "bottom") in lex.spatial_opposites


def test_the_shipped_lexicon_has_no_duplicate_or_conflicting_entries() -> None:
    assert conflicts(lexicon()) == []


@pytest.mark.parametrize(
    ("section", "key", "phrases", "expected"),
    [
        # a phrase listed twice in the way the parser reads it
        ("clauses", "hedges", ("isnt it", "is not it"), "'is not it' reads as 'isnt it'"),
        # a phrase that the parser reads as nothing
        ("clauses", "hedges", ("###",), "'###' normalises to nothing"),
        # the same phrase for two concepts that are not declared to overlap
        ("concepts.colour", "names", ("made of",), "'made of' means several concepts"),
        ("value_synonyms", "glass", ("wooden",), "'wooden' means several values"),
        ("spatial.words", "bottom", ("upper",), "'upper' means several spatial concepts"),
        ("phrasing.feature_words", "shape", ("how big",), "'how big' means several features"),
        # a yes word that is also a no word, a none cue that is also an all cue
        ("confirm", "no", ("yeah",), "'yeah' reads as both 'yes' and 'no'"),
        ("features", "all", ("none of them",), "reads as both 'none' and 'all'"),
        # a feature name the parser can never look up, or one that names another concept
        ("concepts.colour", "features", ("colours",), "'colours' is never matched"),
        ("concepts.colour", "features", ("weave",), "'weave' means 'colour' but names 'fabric'"),
    ],
)
def test_the_conflict_check_finds_each_kind_of_conflict(
    section: str, key: str, phrases: tuple[str, ...], expected: str
) -> None:
    found = conflicts(load_lexicon(_add(section, key, *phrases)))
    assert any(expected in problem for problem in found), found


# ---------------------------------------------------------------- malformed files


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (_with("[clauses]", "[clauses"), "not valid TOML"),
        (_with("[clauses]", "[clauses]\nhedges = []\n"), "not valid TOML"),  # a key given twice
        (_with("[clauses]", "[colours]\nx = 1\n\n[clauses]"), "the file: unknown key 'colours'"),
        (_with("[confirm]\n", "[confirm]\nnope = []\n"), "[confirm]: unknown key 'nope'"),
        (_insert("confirm", "yes", "3, "), "[confirm] yes[0]: must be a non-empty string, got 3"),
        (_add("confirm", "yes", " "), "[confirm] yes[0]: must be a non-empty string, got ' '"),
        (_add("confirm", "yes", "Yes"), "[confirm] yes[0]: must be lower case and trimmed"),
        (_add("clauses", "hedges", "sort of"), "'sort of' is listed twice (first at [0])"),
        (
            re.sub(r"\nhedges = \[.*?\]\n", '\nhedges = "sort of"\n', SHIPPED, count=1, flags=re.S),
            "[clauses] hedges: must be a list of phrases, got str",
        ),
        (_add("spatial", "opposites", "under"), "[spatial] opposites[0]: must be a pair"),
        (_insert("spatial", "opposites", '["top", "under"], '), "'under' is not a spatial"),
        (_with("[concepts.colour]\n", "[concepts.colour]\nsynonyms = []\n"), "key 'synonyms'"),
        (
            _add("concepts.colour", "features", "material"),
            "'material' already means the concept 'colour'",
        ),
        (_with("\nfirst = 0", '\nfirst = "one"'), "[spatial.ordinals] first: must be an integer"),
        (_insert("overlaps", "values", '["glass"], '), "[overlaps] values[0]: a group needs two"),
        (_with('["material", "fabric"],', '["material", "fabrics"],'), "'fabrics' is not defined"),
    ],
)
def test_a_malformed_lexicon_fails_naming_the_bad_entry(text: str, expected: str) -> None:
    with pytest.raises(LexiconError, match=re.escape(expected)):
        load_lexicon(text, source="bad.toml")


def test_a_missing_section_is_named() -> None:
    text = re.sub(r"\[location\]\n(?:.*\n)*?\n(?=#)", "", SHIPPED, count=1)
    assert "[location]" not in text
    with pytest.raises(LexiconError, match=re.escape("bad.toml: the file: missing key 'location'")):
        load_lexicon(text, source="bad.toml")
