"""The hand-written dev set (evals/dev) is independent of the eval sets and of training.

It chooses between adapters and recipes, so it must score what the held-out sets score (answers
typed by people, in domains whose feature names the parser was never given) without being one
of them. The schema and domain checks it shares with the eval sets are in test_eval_datasets.py;
that no training or calibration draw holds a dev answer is in test_training_separation.py.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from dialogue.parsing.training.synth import held_out_answers, normalise_answer
from inference.domain import load_domain, shipped_domain_names
from tests.evals.dataset_checks import (
    DEV_DOMAINS,
    DEV_SET,
    FILES,
    HELD_OUT_DOMAINS,
    check_covers_every_kind,
    check_domain_files_are_new,
    check_loader_finds_domains,
    check_tagged_and_all_different,
    held_out_concepts,
    load_cases,
    normalise,
    parser_vocabulary_files,
    term_pattern,
)
from tests.paths import ROOT


def _dev_domain_files() -> list[Path]:
    return sorted(DEV_DOMAINS.glob("*.json"))


def test_dev_domains_are_new() -> None:
    taken = set(shipped_domain_names()) | {p.stem for p in HELD_OUT_DOMAINS.glob("*.json")}
    check_domain_files_are_new(_dev_domain_files(), taken, least=3)


def test_dev_covers_its_domains_and_every_kind() -> None:
    cases = load_cases(DEV_SET)
    per_domain = Counter(case["domain"] for case in cases)
    assert set(per_domain) == {p.stem for p in _dev_domain_files()}, per_domain
    check_covers_every_kind(cases)


def test_dev_cases_are_tagged_all_different_and_named_by_domain() -> None:
    cases = load_cases(DEV_SET)
    check_tagged_and_all_different(cases)
    prefixes = {case["domain"]: case["id"].rsplit("-", 1)[0] for case in cases}
    assert len(set(prefixes.values())) == len(prefixes), f"two domains share a prefix: {prefixes}"
    for case in cases:
        assert case["id"].startswith(prefixes[case["domain"]] + "-"), case["id"]
        assert case["id"].startswith("dev-"), case["id"]


def test_no_dev_answer_is_an_eval_answer() -> None:
    """Matched after case-folding and collapsing white space, which the exact check across
    files (test_no_answer_is_shared_between_files) does not do."""
    evals = {normalise(case["answer"]): name for name in FILES for case in load_cases(name)}
    for case in load_cases(DEV_SET):
        answer = normalise(case["answer"])
        assert answer not in evals, f"{case['id']} is also in {evals.get(answer)}"


def test_no_dev_feature_is_an_eval_concept_or_in_the_parser_vocabulary() -> None:
    """The dev domains' feature names are words the parser was never given, as the unseen
    domains' are, and none is a word of an unseen domain's concept."""
    features = {
        (path.stem, feature.name)
        for path in _dev_domain_files()
        for feature in load_domain(path).features
    }
    assert len(features) >= 9, features
    eval_terms = {
        term.casefold()
        for per_domain in held_out_concepts().values()
        for words in per_domain.values()
        for term in words
    }
    texts = {path: path.read_text(encoding="utf-8") for path in parser_vocabulary_files()}
    hits = []
    for dom, feature in sorted(features):
        pattern = term_pattern(feature)
        hits += [
            f"{dom}.{feature} is the eval concept word {t!r}"
            for t in eval_terms
            if pattern.fullmatch(t)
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


def test_the_eval_loader_finds_the_dev_domains() -> None:
    check_loader_finds_domains(ROOT / "evals" / DEV_SET)
