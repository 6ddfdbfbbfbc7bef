"""The corpus recipes: recipe 2's value words are data, checked when loaded, and reach the
answers with the right labels; recipe 1 stays the draw the older adapters were trained on."""

from __future__ import annotations

import re

import numpy as np
import pytest

from dialogue.parsing.training.corpus import RECIPES, corpus_hash, generate_corpus
from dialogue.parsing.training.domains import (
    concepts,
    is_dev_concept,
    parse_value_words,
    value_words,
)
from tests.dialogue.parsing.made_up_concepts import KNOWN

# The first 300 answers of recipe 1 with seed 0, as drawn before recipes existed: the draw of v6
# and of every adapter trained on its corpus, which must stay the same draw for draw.
RECIPE_ONE_300 = "924ebf1fa04bdb9ccd875d9330a7542f1eb8587d4b0bf025f8753f9def3146e8"


def test_value_words_lines_are_read_into_words_and_clauses() -> None:
    text = "# a comment\n\nflow | thick | gloopy; like treacle | it barely pours\n"
    (said,) = parse_value_words(text, KNOWN).values()
    assert said.words == ("gloopy", "like treacle") and said.clauses == ("it barely pours",)


@pytest.mark.parametrize(
    ("line", "named"),
    [
        ("flow | thick | gloopy", "line 1: expected 'concept | value | words | clauses'"),
        ("colour | thick | gloopy | x", "line 1: unknown concept 'colour'"),
        ("flow | runny | gloopy | x", "line 1: 'runny' is not a value of 'flow'"),
        ("flow | thick |  | it barely pours", "line 1: no words for 'flow' = 'thick'"),
        ("flow | thick | gloopy | really thick", "'really thick' says the value 'thick' itself"),
        ("flow | set-solid | rigid | set solid now", "'set solid now' says the value 'set-solid'"),
        ("flow | thick | not thin | x", "'not thin' says 'thin', another value of 'flow'"),
        (
            "flow | thick | gloopy | dark and slow",
            "'dark and slow' says 'dark', a value of 'shade'",
        ),
        ("flow | thick | gloopy | pale ones", "'pale ones' says 'pale', a value of 'shade' too"),
        (
            "flow | thin | watery | you feel the moisture",
            "'you feel the moisture' says 'the moisture', a word of the dev concept 'wetness'",
        ),
        ("flow | thin | watery | soaking wet", "'wet', a word of the dev concept 'wetness'"),
        ("wetness | wet | soaked | x", "line 1: 'wetness' is a dev concept, held out of training"),
        ("# a comment\n\n  # an indented one\nflow | runny | x | y", "line 4: 'runny' is not a"),
    ],
)
def test_a_bad_value_words_line_is_refused_by_its_number(line: str, named: str) -> None:
    with pytest.raises(ValueError, match=re.escape(named)):
        parse_value_words(line, KNOWN, "value_words.txt")


def test_a_value_given_twice_is_refused() -> None:
    text = "flow | thin | watery | x\nflow | thin | runny | y\n"
    with pytest.raises(ValueError, match=re.escape("line 2: 'flow' = 'thin' is given twice")):
        parse_value_words(text, KNOWN)


def test_the_shipped_value_words_cover_the_training_values_and_no_dev_concept() -> None:
    """Items at fault were dropped from the file, and a value left with none has no line: most
    training values still have other words, and no dev concept has any."""
    words = value_words()
    training = {(c.name, v) for c in concepts() if not is_dev_concept(c.name) for v in c.values}
    assert set(words) <= training
    assert len(words) >= 0.95 * len(training), sorted(training - set(words))


def test_recipe_one_is_still_the_draw_from_before_recipes() -> None:
    rows = generate_corpus(300, np.random.default_rng(0), recipe=1)
    assert corpus_hash(rows) == RECIPE_ONE_300


def test_an_unknown_recipe_is_refused_by_name() -> None:
    named = "unknown corpus recipe 9; the recipes are [1, 2, 3, 4]"
    with pytest.raises(ValueError, match=re.escape(named)):
        generate_corpus(4, np.random.default_rng(0), recipe=9)
    assert sorted(RECIPES) == [1, 2, 3, 4]


# Answer styles that name only the features they count ("it's runny, I think").
COUNTS_WHAT_IT_NAMES = ("plain", "two-part", "hedge", "chatty", "rambling")


def _value_word_answers(recipe: int) -> list[tuple[dict, str]]:
    """Feature answers that say an object's value in other words, with the feature they name."""
    words = value_words()
    found = []
    for row in generate_corpus(2000, np.random.default_rng(5), recipe=recipe):
        if row["question"]["kind"] != "features" or row["style"] not in COUNTS_WHAT_IT_NAMES:
            continue
        for feature, value in row["object"]["features"].items():
            said = words.get((feature, value))
            if said is None:  # a value left without other words
                continue
            text = row["answer"].casefold()
            if any(re.search(rf"\b{re.escape(w)}\b", text) for w in said.words + said.clauses):
                found.append((row, feature))
    return found


def test_recipe_two_says_values_in_other_words_with_the_feature_as_label() -> None:
    found = _value_word_answers(2)
    assert len(found) >= 20
    # These styles name only the features they count: the one said in other words is one.
    wrong = [r["answer"] for r, f in found if f not in r["expected"]["features"]]
    assert len(wrong) < 0.1 * len(found), wrong


def test_recipe_two_puts_an_article_before_values_and_recipe_one_never_does() -> None:
    def with_article(recipe: int) -> int:
        rows = generate_corpus(800, np.random.default_rng(6), recipe=recipe)
        return sum(
            bool(re.search(rf"\ban? {re.escape(v)} (one|thing)\b", row["answer"].casefold()))
            for row in rows
            for v in row["object"]["features"].values()
        )

    assert with_article(1) == 0 < with_article(2)


def test_only_recipe_two_describes_values_in_clauses() -> None:
    """Recipe 3 says values in other words, as recipe 2 does, but never in clauses."""
    words = value_words()

    def described(recipe: int) -> tuple[int, int]:
        said_words = said_clauses = 0
        for row in generate_corpus(1500, np.random.default_rng(8), recipe=recipe):
            text = row["answer"].casefold()
            for feature, value in row["object"]["features"].items():
                said = words.get((feature, value))
                if said is None:
                    continue
                said_words += any(re.search(rf"\b{re.escape(w)}\b", text) for w in said.words)
                said_clauses += any(c in text for c in said.clauses)
        return said_words, said_clauses

    one, two, three = described(1), described(2), described(3)
    assert one[1] == three[1] == 0 < two[1]
    # Recipe 1 says some of these words too, in paraphrases ("how big it is"); recipe 3 more.
    assert three[0] > 2 * one[0]
