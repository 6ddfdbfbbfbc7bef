"""Recipe 4's answers in people's own words: data, checked line by line when loaded, held out of
the dev concepts and the eval sets, and mixed into the features rows with their labels."""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest

from dialogue.parsing.training.corpus import (
    RECIPES,
    corpus_hash,
    generate_corpus,
    held_out_concept_pattern,
)
from dialogue.parsing.training.domains import SynthDomain, concepts, is_dev_concept
from dialogue.parsing.training.natural import (
    NATURAL_STYLES,
    NaturalAnswer,
    NaturalDeck,
    natural_answers,
    natural_domain,
    parse_natural,
)
from dialogue.parsing.training.synth import held_out_answers, normalise_answer
from tests.dialogue.parsing.made_up_concepts import KNOWN
from tests.paths import ROOT

GOOD = {
    "object": "jar of honey",
    "features": {"flow": "thick", "shade": "dark"},
    "answer": "it barely pours",
    "mattered": ["flow"],
    "style": "value-word",
}


def _line(**change: object) -> str:
    return json.dumps({**GOOD, **change})


def test_a_line_is_read_with_its_label() -> None:
    (item,) = parse_natural(_line() + "\n\n", KNOWN)
    assert item.object_name == "jar of honey"
    assert item.features == (("flow", "thick"), ("shade", "dark"))
    assert item.expected() == {"features": ["flow"]}


def test_none_and_unclear_answers_have_their_labels() -> None:
    none, unclear = parse_natural(
        _line(answer="neither", mattered=[], style="none")
        + "\n"
        + _line(answer="¿por qué?", mattered="unclear", style="unclear"),
        KNOWN,
    )
    assert none.expected() == {"features": []}
    assert unclear.mattered is None and unclear.expected() == {"unclear": True}


@pytest.mark.parametrize(
    ("line", "named"),
    [
        ("{not json", "Expecting property name"),
        ('["a list"]', "expected an object, got list"),
        (json.dumps({"object": "x"}), "missing features, answer, mattered, style"),
        (
            '{"object": "jar", "features": {"flow": "thick", "flow": "thin"}}',
            "the key 'flow' is given twice",
        ),
        (_line(object=" "), "object must be a non-empty string, got ' '"),
        (_line(features={"flow": 3}), "features must map concept names to values"),
        (_line(answer=""), "answer must be a non-empty string"),
        (_line(mattered="shade"), "mattered must be a list of offered features or 'unclear'"),
        (_line(mattered=["size"]), "mattered names ['size'], which the object does not offer"),
        (_line(mattered=["flow", "flow"]), "mattered names a feature twice"),
        (_line(features={"flow": "thick"}), "1 features (an object offers 2 to 5)"),
        (_line(features={"flow": "thick", "size": "big"}), "unknown concept 'size'"),
        (
            _line(features={"flow": "thick", "wetness": "wet"}),
            "'wetness' is a dev concept, held out of training",
        ),
        (_line(features={"flow": "runny", "shade": "dark"}), "'runny' is not a value of 'flow'"),
        (_line(style="terse"), "unknown style 'terse'"),
        (_line(answer="x" * 401), "an answer of 401 characters (at most 400)"),
        (
            _line(answer="you can feel the moisture"),
            "the answer says 'the moisture', a word of the dev concept 'wetness', held out",
        ),
        (_line(answer="it's not wet"), "the answer says 'wet', a word of the dev concept"),
        (_line(object="wet wipes"), "the object says 'wet', a word of the dev concept 'wetness'"),
        (_line(style="unclear"), "style 'unclear' with the label ['flow']"),
        (_line(mattered="unclear"), "style 'value-word' with the label unclear"),
        (_line(style="none"), "style 'none' with the label ['flow']"),
        (_line(style="all"), "style 'all' with the label ['flow'], not every offered feature"),
    ],
)
def test_a_bad_line_is_refused_by_its_number(line: str, named: str) -> None:
    where = "natural_answers.jsonl, line 1: "
    with pytest.raises(ValueError, match="^" + re.escape(where) + ".*" + re.escape(named)):
        parse_natural(line, KNOWN, "natural_answers.jsonl")


def test_an_answer_given_twice_is_refused_with_both_lines() -> None:
    """Told apart as answers are: case, spacing and end punctuation aside."""
    text = _line() + "\n" + _line(answer="It  barely pours!", mattered=[], style="none")
    with pytest.raises(
        ValueError, match=re.escape("line 2: the answer 'It  barely pours!' is line 1")
    ):
        parse_natural(text, KNOWN)


def test_the_shipped_answers_cover_the_training_concepts_in_every_style() -> None:
    items = natural_answers()
    assert len(items) >= 1000
    styles = Counter(item.style for item in items)
    assert set(styles) <= NATURAL_STYLES and len(styles) >= 10, styles
    used = {name for item in items for name, _ in item.features}
    training = {c.name for c in concepts() if not is_dev_concept(c.name)}
    assert used <= training
    assert len(used) >= 0.9 * len(training), sorted(training - used)


def test_no_shipped_natural_answer_is_an_eval_answer_or_says_an_eval_concept() -> None:
    """The loader keeps the dev concepts out; this keeps the eval sets' answers and their
    held-out concepts' words out (`held_out_answers`, `unseen_concepts.json`)."""
    held_out = held_out_answers()
    banned = held_out_concept_pattern()
    assert banned is not None and held_out
    shared = [i.answer for i in natural_answers() if normalise_answer(i.answer) in held_out]
    assert not shared
    said = [i.answer for i in natural_answers() if banned.search(json.dumps(_as_dict(i)))]
    assert not said
    eval_objects = {
        obj["name"].casefold()
        for path in (ROOT / "evals" / "datasets" / "domains").glob("*.json")
        for obj in json.loads(path.read_text(encoding="utf-8"))["objects"]
    }
    assert eval_objects
    assert not [
        i.object_name for i in natural_answers() if i.object_name.casefold() in eval_objects
    ]


def _as_dict(item: NaturalAnswer) -> dict[str, object]:
    return {"object": item.object_name, "features": dict(item.features), "answer": item.answer}


def test_a_natural_domain_holds_the_objects_values_and_the_given_places() -> None:
    places = (("L1", "top", ("up top",)), ("L2", "bottom", ()))
    real = NaturalAnswer(
        "tin", (("colour", "red"), ("material", "glass")), "red", ("colour",), "synonym"
    )
    rng = np.random.default_rng(0)
    for _ in range(20):
        dom = natural_domain(rng, real, SynthDomain((), places))
        assert dom.locations == places
        for (concept, values), (name, value) in zip(dom.features, real.features, strict=True):
            assert concept.name == name and value in values and len(values) >= 2
            assert set(values) <= set(concept.values)


def test_the_deck_deals_every_answer_before_any_repeats() -> None:
    items = [
        NaturalAnswer("tin", (("colour", "red"), ("size", "small")), f"answer {i}", (), "none")
        for i in range(5)
    ]
    deck = NaturalDeck(np.random.default_rng(3), items)
    first = [deck.deal() for _ in range(5)]
    second = [deck.deal() for _ in range(5)]
    assert sorted(i.answer for i in first) == sorted(i.answer for i in items)
    assert sorted(i.answer for i in second) == sorted(i.answer for i in items)
    with pytest.raises(ValueError, match="no natural answers"):
        NaturalDeck(np.random.default_rng(0), [])


def test_recipe_four_mixes_natural_answers_into_the_features_rows_with_their_labels() -> None:
    rows = generate_corpus(600, np.random.default_rng(5), recipe=4)
    by_answer = {i.answer: i for i in natural_answers()}
    natural = [r for r in rows if str(r["style"]).startswith("natural-")]
    features = [r for r in rows if r["question"]["kind"] == "features"]
    share = len(natural) / len(features)
    assert abs(share - RECIPES[4].natural_share) < 0.08, share
    for row in natural:
        item = by_answer[row["answer"]]
        assert row["expected"] == item.expected()
        assert row["object"]["features"] == dict(item.features)
        assert row["question"]["features"] == [name for name, _ in item.features]
        for name, value in item.features:
            assert value in row["feature_values"][name]
    assert len({r["answer"] for r in natural}) == len(natural)  # no repeat before the deck ends


def test_dev_rows_take_no_natural_answer() -> None:
    """Natural answers are over training concepts: dev rows, over the held-out ones, never
    take one, even in recipe 4."""
    dev = generate_corpus(300, np.random.default_rng(1), dev=True, recipe=4)
    assert not [r for r in dev if str(r["style"]).startswith("natural-")]
    assert all(is_dev_concept(name) for r in dev for name in r["feature_values"])


def test_recipe_four_is_drawn_again_the_same_from_its_seed() -> None:
    first = generate_corpus(300, np.random.default_rng(4), recipe=4)
    again = generate_corpus(300, np.random.default_rng(4), recipe=4)
    other = generate_corpus(300, np.random.default_rng(5), recipe=4)
    assert corpus_hash(first) == corpus_hash(again) != corpus_hash(other)
    assert [r["answer"] for r in first] == [r["answer"] for r in again]
