"""The hand-written dev set (evals/dev) is independent of the eval sets and of training.

It chooses between adapters and recipes, so it must score what the held-out sets score (answers
typed by people, in domains whose concepts the parser was never given) without being one of
them. The schema and domain checks it shares with the eval sets are in test_eval_datasets.py.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from dialogue.parsing.training.corpus import generate_corpus
from dialogue.parsing.training.synth import held_out_answers, normalise_answer
from inference.domain import load_domain, shipped_domain_names
from tests.evals.test_eval_datasets import (
    DEV_DOMAINS,
    DEV_SET,
    FILES,
    HELD_OUT_DOMAINS,
    _concepts,
    _parser_vocabulary_files,
    _term_pattern,
    domain,
    load_cases,
)
from tests.paths import ROOT


def _norm(text: str) -> str:
    return " ".join(text.casefold().split())


def _dev_domain_files() -> list[Path]:
    return sorted(DEV_DOMAINS.glob("*.json"))


def test_dev_domains_are_new() -> None:
    files = _dev_domain_files()
    assert len(files) >= 3, [f.name for f in files]
    taken = set(shipped_domain_names()) | {p.stem for p in HELD_OUT_DOMAINS.glob("*.json")}
    for path in files:
        dom = load_domain(path)  # the domain's own validation
        assert dom.name == path.stem, f"{path.name}: name {dom.name!r} differs from the file name"
        assert dom.name not in taken, f"{dom.name} is a shipped or an eval domain"


def test_dev_covers_its_domains_and_every_kind() -> None:
    cases = load_cases(DEV_SET)
    per_domain = Counter(case["domain"] for case in cases)
    assert set(per_domain) == {p.stem for p in _dev_domain_files()}, per_domain
    kinds = Counter((case["domain"], case["question"]["kind"]) for case in cases)
    for name in per_domain:
        for kind, least in (("features", 25), ("confirm", 12), ("location", 15)):
            assert kinds[name, kind] >= least, f"only {kinds[name, kind]} {kind} cases for {name}"
        offered = {loc.id for loc in domain(name).locations}
        named = {
            case["expected"]["location"]
            for case in cases
            if case["domain"] == name and "location" in case["expected"]
        }
        assert named == offered, f"{name}: no case expects {sorted(offered - named)}"
    unclear = sum(1 for case in cases if case["expected"] == {"unclear": True})
    assert 0.05 * len(cases) <= unclear <= 0.12 * len(cases), f"{unclear} of {len(cases)}"


def test_dev_cases_are_tagged_and_all_different() -> None:
    cases = load_cases(DEV_SET)
    assert all(case["id"].startswith("dev-") for case in cases)
    untagged = [case["id"] for case in cases if "category" not in case]
    assert not untagged, untagged
    for case in cases:
        if case["category"] in ("non-english", "no-answer", "needs-context"):
            assert case["expected"] == {"unclear": True}, case["id"]
    answers = Counter(_norm(case["answer"]) for case in cases)
    assert not [a for a, n in answers.items() if n > 1]


def test_no_dev_answer_is_an_eval_answer() -> None:
    """Told apart after casing and spacing, which the exact check across files does not."""
    evals = {_norm(case["answer"]): name for name in FILES for case in load_cases(name)}
    for case in load_cases(DEV_SET):
        assert _norm(case["answer"]) not in evals, (
            f"{case['id']} is in {evals[_norm(case['answer'])]}"
        )


def test_dev_concepts_are_not_eval_concepts_nor_in_the_parser_vocabulary() -> None:
    """The dev domains' features are concepts the parser was never given, as the unseen
    domains' are, and none is a concept of the unseen domains."""
    features = {
        (path.stem, feature.name)
        for path in _dev_domain_files()
        for feature in load_domain(path).features
    }
    assert len(features) >= 9, features
    eval_terms = {
        term.casefold()
        for per_domain in _concepts().values()
        for words in per_domain.values()
        for term in words
    }
    texts = {path: path.read_text(encoding="utf-8") for path in _parser_vocabulary_files()}
    hits = []
    for dom, feature in sorted(features):
        pattern = _term_pattern(feature)
        hits += [
            f"{dom}.{feature} is an eval concept word" for t in eval_terms if pattern.fullmatch(t)
        ]
        hits += [
            f"{dom}.{feature} in {path.relative_to(ROOT)}"
            for path, text in texts.items()
            if pattern.search(text)
        ]
    assert not hits, "\n".join(hits)


def test_the_corpus_skips_dev_answers() -> None:
    skipped = held_out_answers()
    for case in load_cases(DEV_SET):
        assert normalise_answer(case["answer"]) in skipped, case["id"]


def test_no_dev_answer_was_a_training_answer_of_the_shipped_adapter(tmp_path: Path) -> None:
    """The corpus skips dev answers, so a dev answer that the shipped adapter was trained on
    would change its corpus from the one it was trained on: dev answers are written clear of
    it instead (nine short ones, "no idea", "bottom drawer", were reworded)."""
    manifest = json.loads(
        (ROOT / "dialogue" / "adapters" / "parser-lora" / "manifest.json").read_text()
    )
    evals_only = held_out_answers(dev_folder=tmp_path)
    rows = generate_corpus(
        int(manifest["corpus_rows"]),
        np.random.default_rng(int(manifest["seed"])),
        held_out=evals_only,
    )
    trained = {normalise_answer(row["answer"]) for row in rows}
    for case in load_cases(DEV_SET):
        assert normalise_answer(case["answer"]) not in trained, case["id"]
