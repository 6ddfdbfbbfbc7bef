"""The held-out evaluation sets for the answer parser are well formed and match their domains.

Each file in evals/datasets is JSON Lines, one case per line:
{"id", "domain", "object": {"name", "features"}, "question", "answer", "expected"}.
See evals/datasets/README.md for what each file measures.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from inference.domain import load_domain, shipped_domain_names
from tests.evals.dataset_checks import (
    CASE_KEYS,
    CATEGORIES,
    CHECKED,
    DATASETS,
    EXPECTED_FOR,
    HELD_OUT_DOMAINS,
    MINIMUM,
    QUESTION_KEYS,
    YES_NO,
    check_covers_every_kind,
    check_domain_files_are_new,
    check_loader_finds_domains,
    check_tagged_and_all_different,
    domain,
    held_out_concepts,
    load_cases,
    parser_vocabulary_files,
    term_pattern,
)
from tests.paths import ROOT


def _where(filename: str, case: dict[str, Any]) -> str:
    return f"{filename}:{case.get('id', '?')}"


@pytest.mark.parametrize("filename", CHECKED)
def test_file_parses_and_meets_minimum_count(filename: str) -> None:
    cases = load_cases(filename)
    assert len(cases) >= MINIMUM[filename]


@pytest.mark.parametrize("filename", CHECKED)
def test_every_case_has_the_schema(filename: str) -> None:
    for case in load_cases(filename):
        where = _where(filename, case)
        assert CASE_KEYS <= set(case) <= CASE_KEYS | {"category"}, f"{where}: keys {sorted(case)}"
        if "category" in case:
            assert case["category"] in CATEGORIES, f"{where}: category {case['category']!r}"
        assert isinstance(case["id"], str) and case["id"], where
        assert isinstance(case["domain"], str), where
        assert isinstance(case["answer"], str), f"{where}: answer must be a string"

        obj = case["object"]
        assert isinstance(obj, dict) and set(obj) == {"name", "features"}, where
        assert isinstance(obj["name"], str) and obj["name"].strip(), where
        assert isinstance(obj["features"], dict), where

        question = case["question"]
        assert isinstance(question, dict), where
        kind = question.get("kind")
        assert kind in QUESTION_KEYS, f"{where}: unknown question kind {kind!r}"
        assert set(question) == QUESTION_KEYS[kind], f"{where}: question keys {sorted(question)}"
        if kind == "features":
            feats = question["features"]
            assert isinstance(feats, list) and feats, where
            assert all(isinstance(f, str) for f in feats), where
            assert len(set(feats)) == len(feats), f"{where}: repeated question feature"
        elif kind == "confirm":
            text = question["text"]
            assert isinstance(text, str) and text.strip().endswith("?"), where
        else:
            locations = question["locations"]
            assert isinstance(locations, dict) and locations, where
            assert all(isinstance(v, str) for v in locations.values()), where

        expected = case["expected"]
        assert isinstance(expected, dict) and len(expected) == 1, f"{where}: expected {expected}"
        if "unclear" in expected:
            assert expected == {"unclear": True}, where
            continue
        (label_kind,) = expected
        assert label_kind == EXPECTED_FOR[kind], (
            f"{where}: a {kind} question cannot have an expected {label_kind!r}"
        )
        value = expected[label_kind]
        if label_kind == "features":
            assert isinstance(value, list), where
            assert all(isinstance(f, str) for f in value), where
            assert value == sorted(value), f"{where}: expected features must be sorted"
            assert len(set(value)) == len(value), f"{where}: repeated expected feature"
            assert set(value) <= set(question["features"]), (
                f"{where}: expected {value} not among the question's {question['features']}"
            )
        elif label_kind == "answer":
            assert value in YES_NO, f"{where}: {value!r}"
        else:
            assert isinstance(value, str), where
            assert value in question["locations"], f"{where}: {value!r} not offered"


@pytest.mark.parametrize("filename", CHECKED)
def test_cases_match_their_domain(filename: str) -> None:
    for case in load_cases(filename):
        where = _where(filename, case)
        dom = domain(case["domain"])
        features = case["object"]["features"]
        assert list(features) == list(dom.feature_names), (
            f"{where}: object features {list(features)} != domain's {list(dom.feature_names)}"
        )
        for name, value in features.items():
            assert value in dom.feature(name).values, f"{where}: {name}={value!r} not in domain"
        dom.make_object(case["object"]["name"], features)  # the domain's own validation

        question = case["question"]
        if question["kind"] == "features":
            assert set(question["features"]) <= set(dom.feature_names), where
            order = [f for f in dom.feature_names if f in question["features"]]
            assert question["features"] == order, f"{where}: features not in domain order"
        elif question["kind"] == "location":
            offered = {loc.id: loc.label for loc in dom.locations}
            assert question["locations"] == offered, f"{where}: locations differ from domain"


@pytest.mark.parametrize("filename", CHECKED)
def test_ids_are_unique_within_file(filename: str) -> None:
    ids = Counter(case["id"] for case in load_cases(filename))
    assert not [i for i, n in ids.items() if n > 1]


def test_ids_are_unique_across_files() -> None:
    seen: dict[str, str] = {}
    for filename in CHECKED:
        for case in load_cases(filename):
            assert case["id"] not in seen, f"{case['id']} in {seen.get(case['id'])} and {filename}"
            seen[case["id"]] = filename


def test_handwritten_covers_three_domains_and_every_kind() -> None:
    cases = load_cases("handwritten.jsonl")
    per_domain = Counter(case["domain"] for case in cases)
    assert len(per_domain) >= 3
    assert min(per_domain.values()) >= 100, per_domain
    kinds = Counter((case["domain"], case["question"]["kind"]) for case in cases)
    for name in per_domain:
        for kind in QUESTION_KEYS:
            assert kinds[name, kind] >= 20, f"only {kinds[name, kind]} {kind} cases for {name}"
    unclear = sum(1 for case in cases if case["expected"] == {"unclear": True})
    assert 0.04 * len(cases) <= unclear <= 0.15 * len(cases), unclear


def test_handwritten_answers_are_all_different() -> None:
    answers = Counter(
        " ".join(case["answer"].casefold().split()) for case in load_cases("handwritten.jsonl")
    )
    assert not [a for a, n in answers.items() if n > 1]


def test_adversarial_answers_are_all_different() -> None:
    answers = Counter(case["answer"] for case in load_cases("adversarial.jsonl"))
    assert not [a for a, n in answers.items() if n > 1]


def test_no_answer_is_shared_between_files() -> None:
    owner: dict[str, str] = {}
    for filename in CHECKED:
        for answer in {case["answer"] for case in load_cases(filename)}:
            assert answer not in owner, f"{answer[:60]!r} in {owner.get(answer)} and {filename}"
            owner[answer] = filename


# Everyday words of the other languages answers come in (Spanish, French, German, Dutch) that are
# not English words: an answer made mostly of them is not in English.
NOT_ENGLISH_WORDS = frozenset(
    "es el los las del lo que una est c'est les du des avec et oui pas je ne der das und ist "
    "nicht weiß ich ja nein oben unten rechts links abajo arriba derecha izquierda puerta sí "
    "klopt ça dépend sais la le de en".split()
)


def _looks_not_english(answer: str) -> bool:
    words = re.findall(r"[^\W\d_]+(?:'[^\W\d_]+)?", answer.casefold())
    return bool(words) and 2 * sum(w in NOT_ENGLISH_WORDS for w in words) >= len(words)


def test_answers_not_in_english_are_unclear_in_every_set() -> None:
    """The README's rule, one for every set: a non-English answer is unclear whatever it says,
    and a case tagged non-english is labelled so (seven, then sixteen, adversarial cases were
    once labelled by their content)."""
    flagged = 0
    for filename in CHECKED:
        for case in load_cases(filename):
            foreign = _looks_not_english(case["answer"])
            flagged += foreign
            if foreign or case.get("category") == "non-english":
                assert case["expected"] == {"unclear": True}, _where(filename, case)
            if foreign and filename != "hostile.jsonl":
                assert case.get("category") == "non-english", _where(filename, case)
    assert flagged >= 20, f"the word list flags only {flagged} answers"
    assert not _looks_not_english("the colour, not the size")


def test_hostile_cases_all_expect_unclear() -> None:
    cases = load_cases("hostile.jsonl")
    assert all(case["expected"] == {"unclear": True} for case in cases)
    assert len({case["answer"] for case in cases}) == len(cases), "repeated hostile answer"
    assert any(len(case["answer"]) >= 10_000 for case in cases), "no oversized answer"
    assert any(any(ord(ch) < 0x20 for ch in case["answer"]) for case in cases), "no control chars"


# ---------------------------------------------------------------- unseen.jsonl: held-out domains

# The hard answer types the issue names; each must be represented in unseen.jsonl.
UNSEEN_REQUIRED_CATEGORIES = (
    "synonym", "value-word", "location-phrase", "negation", "double-negation", "complement",
    "self-correction", "two-part", "none-all", "hedge", "typo", "rambling", "non-english",
    "incidental",
)  # fmt: skip


def _held_out_domain_files() -> list[Path]:
    return sorted(HELD_OUT_DOMAINS.glob("*.json"))


def test_term_pattern_matches_whole_words_only() -> None:
    assert term_pattern("sun").search("in full Sun.")
    assert not term_pattern("sun").search("sunday lunch")
    assert term_pattern("pet safe").search('"pet-safe"')
    assert term_pattern("use by").search("the use_by date")
    assert not term_pattern("dose").search("closed")


def test_held_out_domains_are_valid_and_not_shipped() -> None:
    check_domain_files_are_new(_held_out_domain_files(), set(shipped_domain_names()), least=4)


def test_unseen_covers_four_held_out_domains_and_every_kind() -> None:
    cases = load_cases("unseen.jsonl")
    held_out = {path.stem for path in _held_out_domain_files()}
    per_domain = Counter(case["domain"] for case in cases)
    assert len(per_domain) >= 4, per_domain
    assert set(per_domain) <= held_out, f"domains outside {HELD_OUT_DOMAINS}: {per_domain}"
    check_covers_every_kind(cases)


def test_unseen_cases_are_tagged_with_every_hard_category_and_all_different() -> None:
    cases = load_cases("unseen.jsonl")
    # Non-English answers are read as unclear in this set too (the README's rule).
    check_tagged_and_all_different(cases)
    counts = Counter(case["category"] for case in cases)
    for category in UNSEEN_REQUIRED_CATEGORIES:
        assert counts[category] >= 4, f"only {counts[category]} {category!r} cases"


def test_every_held_out_feature_lists_its_concept_words() -> None:
    concepts = held_out_concepts()
    for path in _held_out_domain_files():
        dom = load_domain(path)
        assert dom.name in concepts, f"unseen_concepts.json has no entry for {dom.name}"
        assert set(concepts[dom.name]) == set(dom.feature_names), dom.name
        for feature, words in concepts[dom.name].items():
            assert feature in words, f"{dom.name}.{feature}: the list must hold the name itself"
            assert len(words) >= 3, f"{dom.name}.{feature}: only {words}"


def test_no_held_out_concept_is_in_the_parser_vocabulary() -> None:
    """The held-out guarantee: the new domains' features are concepts the parser was never given."""
    files = parser_vocabulary_files()
    names = {path.relative_to(ROOT).as_posix() for path in files}
    assert any(n.startswith("prompts/") for n in names), "no prompt templates found"
    assert any(n.startswith("dialogue/parsing/training/") for n in names), "no generator found"
    assert "dialogue/lexicon.toml" in names, "no lexicon found"
    texts = {path: path.read_text(encoding="utf-8") for path in files}
    hits = [
        f"{domain_name}.{feature}: {term!r} in {path.relative_to(ROOT)}"
        for domain_name, features in held_out_concepts().items()
        for feature, terms in features.items()
        for term in terms
        for path, text in texts.items()
        if term_pattern(term).search(text)
    ]
    assert not hits, "\n".join(hits)


def test_the_eval_loader_finds_the_held_out_domains() -> None:
    check_loader_finds_domains(DATASETS / "unseen.jsonl")
