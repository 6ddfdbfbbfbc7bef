"""What the eval sets' tests and the dev set's tests share: the loader, the schema's constants,
the parser's vocabulary files, and the checks that a set covers its domains."""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Sequence
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from evals.parse_eval import load_cases as load_eval_cases
from inference.domain import Domain, load_domain
from tests.paths import ROOT

DATASETS = ROOT / "evals" / "datasets"
# The held-out domains of unseen.jsonl: files in the shipped domain format, never shipped.
HELD_OUT_DOMAINS = DATASETS / "domains"
FILES = ("handwritten.jsonl", "adversarial.jsonl", "hostile.jsonl", "unseen.jsonl")
# The hand-written dev set (evals/dev), which chooses between adapters: the same format and
# labelling rules, so the same checks; its own are in test_dev_set.py. A file name with a folder
# is read from evals/, a bare one from evals/datasets.
DEV_SET = "dev/handwritten.jsonl"
DEV_DOMAINS = ROOT / "evals" / "dev" / "domains"
CHECKED = (*FILES, DEV_SET)
MINIMUM = {
    "handwritten.jsonl": 300,
    "adversarial.jsonl": 170,
    "hostile.jsonl": 220,
    "unseen.jsonl": 240,
    DEV_SET: 200,
}

CASE_KEYS = {"id", "domain", "object", "question", "answer", "expected"}
# Optional per-case tag: what makes the answer hard (see evals/datasets/README.md).
CATEGORIES = {
    "plain", "synonym", "value-word", "location-phrase", "negation", "double-negation",
    "complement", "self-correction", "two-part", "none-all", "hedge", "typo", "rambling",
    "non-english", "incidental", "dismissed", "no-answer", "needs-context",
}  # fmt: skip
QUESTION_KEYS = {"features": {"kind", "features"}, "confirm": {"kind", "text"},
                 "location": {"kind", "locations"}}  # fmt: skip
# Which kind of expected label each question kind admits, besides {"unclear": true}.
EXPECTED_FOR = {"features": "features", "confirm": "answer", "location": "location"}
YES_NO = {"yes", "no", "unsure"}


def _no_constants(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")


@cache
def load_cases(filename: str) -> tuple[dict[str, Any], ...]:
    path = ROOT / "evals" / filename if "/" in filename else DATASETS / filename
    raw = path.read_bytes()
    text = raw.decode("utf-8")  # strict: invalid UTF-8 fails here
    assert text.endswith("\n"), f"{filename} must end with a newline"
    cases = []
    # Split on "\n" only: str.splitlines would also split on U+2028 and friends inside answers.
    for number, line in enumerate(text[:-1].split("\n"), 1):
        assert line.strip(), f"{filename}:{number}: blank line"
        try:
            # json.loads is strict by default: raw control characters in strings are rejected,
            # so they must be written escaped ("\\u0000").
            case = json.loads(line, parse_constant=_no_constants)
        except ValueError as exc:
            pytest.fail(f"{filename}:{number}: not valid JSON: {exc}")
        assert isinstance(case, dict), f"{filename}:{number}: not a JSON object"
        cases.append(case)
    return tuple(cases)


@cache
def domain(name: str) -> Domain:
    return load_domain(name, extra_dirs=(HELD_OUT_DOMAINS, DEV_DOMAINS))


# Where the parser's own vocabulary lives: none of the held-out concepts may appear there. Globs,
# so that the check follows the lexicon when it moves into a data file (dialogue/vocabulary*).
PARSER_VOCABULARY_GLOBS = (
    "dialogue/lexicon.*",
    "dialogue/vocabulary*",
    "dialogue/**/vocabulary*",
    "prompts/*.j2",
    # the generators of training and calibration answers, wherever training code lives
    "dialogue/parsing/training",
    "inference/domains/*.json",
)


def held_out_concepts() -> dict[str, dict[str, list[str]]]:
    raw = json.loads((DATASETS / "unseen_concepts.json").read_text(encoding="utf-8"))
    return {k: v for k, v in raw.items() if not k.startswith("_")}


def parser_vocabulary_files() -> list[Path]:
    found: set[Path] = set()
    for pattern in PARSER_VOCABULARY_GLOBS:
        for path in ROOT.glob(pattern):
            if path.is_dir():  # a vocabulary folder: every file in it
                found.update(p for p in path.rglob("*") if p.is_file())
            elif path.is_file():
                found.add(path)
    return sorted(found)


def term_pattern(term: str) -> re.Pattern[str]:
    """A whole-word, case-blind match; spaces, hyphens and underscores match each other."""
    words = [re.escape(w) for w in re.split(r"[\s_-]+", term.strip()) if w]
    return re.compile(r"(?<![a-z0-9])" + r"[\s_-]+".join(words) + r"(?![a-z0-9])", re.IGNORECASE)


def normalise(answer: str) -> str:
    """Case-folded, with runs of white space as one space: how answers are told apart."""
    return " ".join(answer.casefold().split())


def check_domain_files_are_new(files: Sequence[Path], taken: set[str], least: int) -> None:
    """At least `least` valid domain files, each named as its file and none a name in `taken`."""
    assert len(files) >= least, [f.name for f in files]
    for path in files:
        dom = load_domain(path)  # the domain's own validation
        assert dom.name == path.stem, f"{path.name}: name {dom.name!r} differs from the file name"
        assert dom.name not in taken, f"{dom.name} is already a shipped or an eval domain"


def check_covers_every_kind(cases: Sequence[dict[str, Any]]) -> None:
    """Each domain of `cases` has at least 25 features, 12 yes/no and 15 place questions, and
    each of its places is expected somewhere; 5-12% of the answers are unclear."""
    kinds = Counter((case["domain"], case["question"]["kind"]) for case in cases)
    for name in {case["domain"] for case in cases}:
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


def check_tagged_and_all_different(cases: Sequence[dict[str, Any]]) -> None:
    """Every case has a category, the categories that carry no answer are labelled unclear, and
    no two answers are the same once normalised."""
    untagged = [case["id"] for case in cases if "category" not in case]
    assert not untagged, untagged
    for case in cases:
        if case["category"] in ("non-english", "no-answer", "needs-context"):
            assert case["expected"] == {"unclear": True}, case["id"]
    answers = Counter(normalise(case["answer"]) for case in cases)
    assert not [a for a, n in answers.items() if n > 1]


def check_loader_finds_domains(dataset: Path) -> None:
    """`clarify eval parse` reads every case of `dataset` with its domain's places and values:
    it looks for domains beside the dataset, and without them would take the objects' own
    values for the only ones."""
    for case in load_eval_cases(dataset):
        dom = domain(case.domain)
        assert dict(case.context.locations) == {loc.id: loc.label for loc in dom.locations}
        values = {f.name: f.values for f in dom.features}
        assert dict(case.context.feature_values) == values, case.id
