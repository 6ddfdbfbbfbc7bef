"""The simulated person's free-text writer: varied, deterministic, and separate from the
parser's training templates (so free-text results do not measure recall of those templates)."""

from __future__ import annotations

import ast
import re
from collections import Counter
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import inference as inf
from dialogue.parsing.training import answers as corpus_answers
from dialogue.parsing.training import natural
from dialogue.parsing.training import phrases as corpus_phrases
from dialogue.parsing.training import synth as synth_answers
from evals import answer_writer as aw
from tests.paths import ROOT

DOMAINS = ("dishwasher", "pantry", "laundry")


def _questions_and_values(domain: inf.Domain, rng: np.random.Generator):
    """A question about a random object with a random intended answer of its kind."""
    obj = domain.objects[int(rng.integers(len(domain.objects)))]
    roll = rng.random()
    if roll < 0.5:
        question: inf.Question = inf.FeatureQuestion(obj.name, domain.feature_names)
        if rng.random() < 0.1:
            return question, None
        subset = frozenset(f for f in domain.feature_names if rng.random() < 0.45)
        return question, subset
    if roll < 0.75:
        loc = domain.location_ids[int(rng.integers(len(domain.location_ids)))]
        value = ("yes", "no", "unsure")[int(rng.integers(3))]
        return inf.StateQuestion(obj.name, loc), value
    loc = domain.location_ids[int(rng.integers(len(domain.location_ids)))]
    return inf.LocationQuestion(obj.name), loc


def _written(n: int, seed: int) -> list[aw.WrittenAnswer]:
    rng = np.random.default_rng(seed)
    domains = [inf.load_domain(name) for name in DOMAINS]
    out = []
    for i in range(n):
        domain = domains[i % len(domains)]
        question, value = _questions_and_values(domain, rng)
        out.append(aw.write_answer(domain, question, value, rng))
    return out


def _normal(text: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"[^a-z0-9' ]", " ", text.lower())).strip()


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            prefix = "evals." if node.level else ""
            names.add(prefix + node.module)
    return names


def test_writer_imports_nothing_from_the_parser_or_its_templates():
    imported = _imports(ROOT / "evals" / "answer_writer.py")
    forbidden = ("dialogue", "evals.synth_answers", "synth_answers", "parse_training")
    assert not [m for m in imported if m.startswith(forbidden) or m.endswith(forbidden)]
    assert imported <= {
        "__future__",
        "collections.abc",
        "dataclasses",
        "numpy",
        "inference.domain",
        "inference.evidence",
    }


def test_no_written_answer_duplicates_a_training_template():
    ours = {_normal(w.text) for w in _written(6000, seed=0)}
    theirs = {
        _normal(row["answer"]) for row in synth_answers.generate(8000, np.random.default_rng(0))
    }
    assert len(ours) > 500 and len(theirs) > 500
    overlap = ours & theirs
    assert not overlap, sorted(overlap)[:20]


def _phrase_tables(*modules: ModuleType, skip: frozenset[str] = frozenset()) -> dict[str, str]:
    """Every string of the modules' upper-case tables, normalised (case, spacing, end
    punctuation, each `{slot}` as `{}`: the writers name their slots differently), with the
    table it came from. A table imported into a later module counts once, under the first."""
    out: dict[str, str] = {}
    seen: set[int] = set()
    for module in modules:
        for name, table in vars(module).items():
            if not name.isupper() or name in skip or id(table) in seen:
                continue
            if not isinstance(table, tuple | list) or not table:
                continue
            if not all(isinstance(item, str) for item in table):
                continue
            seen.add(id(table))
            for item in table:
                key = re.sub(r"\{\w*\}", "{}", " ".join(item.casefold().split())).strip(" .!?,")
                out.setdefault(key, f"{module.__name__}.{name}")
    return out


def test_no_frame_of_the_writer_is_a_frame_of_the_training_generators():
    """A frame the corpus or calibration generators share with the writer ("the lot, minus {}")
    would be taught, and the grid would measure its recall."""
    # STYLES names the writer's styles ("yes", "none"): labels, not answers it writes.
    grid = _phrase_tables(aw, skip=frozenset({"STYLES"}))
    taught = _phrase_tables(corpus_phrases, corpus_answers, synth_answers)
    assert len(grid) > 50 and len(taught) > 300, (len(grid), len(taught))
    shared = sorted(f"{f!r}: {grid[f]} and {taught[f]}" for f in set(grid) & set(taught))
    assert not shared, "\n".join(shared)


def _said_in(frame: str) -> re.Pattern[str]:
    """A whole normalised answer that a frame ("every one of those bar {}") writes, any slot."""
    return re.compile("^" + ".+".join(re.escape(part) for part in frame.split("{}")) + "$")


def test_no_natural_training_answer_is_written_by_a_frame_of_the_writer():
    """Answers people wrote for the corpus (recipe 4) are not templates, so the frame check above
    cannot see them: none may be an answer some frame of the writer would write, whatever its
    slot holds. A frame of fewer than two words of its own ("{}", "{}?") says nothing."""
    grid = _phrase_tables(aw, skip=frozenset({"STYLES"}))
    frames = {f: _said_in(f) for f in grid if len(re.sub(r"\{\}", " ", f).split()) >= 2}
    # Normalised as the frames are: case, spacing and end punctuation aside.
    written = [natural.answer_key(item.answer) for item in natural.natural_answers()]
    assert len(frames) > 40 and len(written) > 1000
    shared = [f"{a!r}: {grid[f]} {f!r}" for f, p in frames.items() for a in written if p.match(a)]
    assert not shared, "\n".join(shared)
    # The check would see one: the writer's own complement frame, filled in.
    assert frames["every one of those bar {}"].match("every one of those bar the smell")


def test_writer_is_deterministic_and_varied():
    a = _written(600, seed=5)
    assert a == _written(600, seed=5)
    assert a != _written(600, seed=6)
    assert len({w.text for w in a}) > 300
    styles = Counter(w.style for w in _written(4000, seed=1))
    assert set(styles) == set(aw.STYLES)


@pytest.mark.parametrize("domain_name", DOMAINS)
def test_every_answer_is_nonempty_text(domain_name):
    domain = inf.load_domain(domain_name)
    rng = np.random.default_rng(2)
    obj = domain.objects[0]
    feature_q = inf.FeatureQuestion(obj.name, domain.feature_names)
    values: list[tuple[inf.Question, object]] = [
        (feature_q, frozenset()),
        (feature_q, frozenset(domain.feature_names)),
        (feature_q, None),
        (inf.StateQuestion(obj.name, domain.location_ids[0]), "unsure"),
        (inf.LocationQuestion(obj.name), None),
    ]
    for feature in domain.feature_names:
        values.append((feature_q, frozenset({feature})))
    for loc in domain.location_ids:
        values.append((inf.LocationQuestion(obj.name), loc))
    for question, value in values:
        for _ in range(20):
            text = aw.write_answer(domain, question, value, rng).text  # type: ignore[arg-type]
            assert text.strip() and "{" not in text and "  " not in text


def test_no_typos_when_the_rate_is_zero():
    domain = inf.load_domain("dishwasher")
    rng = np.random.default_rng(0)
    q = inf.FeatureQuestion("red glass cup", domain.feature_names)
    styles = {
        aw.write_answer(domain, q, frozenset({"color"}), rng, typo_rate=0.0).style
        for _ in range(300)
    }
    assert "typo" not in styles


@pytest.mark.parametrize(
    ("question", "value"),
    [
        (inf.FeatureQuestion("red glass cup", ("color", "material", "type")), "color"),
        (inf.StateQuestion("red glass cup", "Q1"), "maybe"),
        (inf.LocationQuestion("red glass cup"), "Q9"),
    ],
)
def test_bad_values_are_rejected(question, value):
    domain = inf.load_domain("dishwasher")
    with pytest.raises(ValueError, match="got"):
        aw.write_answer(domain, question, value, np.random.default_rng(0))
    with pytest.raises(ValueError, match="typo_rate"):
        aw.write_answer(domain, question, None, np.random.default_rng(0), typo_rate=2.0)
