"""The made-up domains of the fine-tuning corpus: attribute concepts (`concepts.txt`, name |
paraphrases | values), the other ways people say a value (`value_words.txt`), and location
layouts (racks, shelves, drawers, bins... with top/bottom, left/right, ordinal and colour words,
and household places known by what is kept there).

A share of the concepts (`is_dev_concept`) is held out of training for the dev score.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

CONCEPTS_FILE = Path(__file__).with_name("concepts.txt")
VALUE_WORDS_FILE = Path(__file__).with_name("value_words.txt")
DEV_SHARE = 7  # one concept in 7 is held out for the dev score


@dataclass(frozen=True, slots=True)
class Concept:
    name: str
    paraphrases: tuple[str, ...]
    values: tuple[str, ...]


@cache
def concepts() -> tuple[Concept, ...]:
    out = []
    for line in CONCEPTS_FILE.read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, paras, values = (part.strip() for part in line.split("|"))
        out.append(
            Concept(
                name,
                tuple(p.strip() for p in paras.split(";") if p.strip()),
                tuple(v.strip() for v in values.split(",") if v.strip()),
            )
        )
    return tuple(out)


@dataclass(frozen=True, slots=True)
class ValueWords:
    """How people say that an object has a value without the value's own word: words that
    follow "it's" ("runny" for liquid, "a powder") and clauses that describe it ("you can pour
    it"). Reading those takes knowing what the value means, not matching the domain's list."""

    words: tuple[str, ...]
    clauses: tuple[str, ...]


def parse_value_words(
    text: str, known: Sequence[Concept], source: str = "value words"
) -> dict[tuple[str, str], ValueWords]:
    """`concept | value | word; word | clause; clause` lines, checked against the concepts and
    refused with their line number: a concept or value that does not exist, a dev concept (held
    out of training), or an item that `value_word_fault` finds at fault. So a typo cannot
    silently drop a value's words, nor an item teach a label the row does not have."""
    values = {c.name: set(c.values) for c in known}
    terms = _value_word_terms(known)
    out: dict[tuple[str, str], ValueWords] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{source}, line {number}"
        parts = [part.strip() for part in line.split("|")]
        if len(parts) != 4:
            raise ValueError(f"{where}: expected 'concept | value | words | clauses', got {line!r}")
        name, value, words, clauses = parts
        if name not in values:
            raise ValueError(f"{where}: unknown concept {name!r}")
        if is_dev_concept(name):
            raise ValueError(f"{where}: {name!r} is a dev concept, held out of training")
        if value not in values[name]:
            raise ValueError(f"{where}: {value!r} is not a value of {name!r}")
        if (name, value) in out:
            raise ValueError(f"{where}: {name!r} = {value!r} is given twice")
        said = ValueWords(
            tuple(w.strip() for w in words.split(";") if w.strip()),
            tuple(c.strip() for c in clauses.split(";") if c.strip()),
        )
        if not said.words:
            raise ValueError(f"{where}: no words for {name!r} = {value!r}")
        for item in said.words + said.clauses:
            fault = value_word_fault(item, name, value, terms)
            if fault:
                raise ValueError(f"{where}: {item!r} says {fault}")
        out[(name, value)] = said
    return out


ValueWordTerms = tuple[tuple[str, str, bool, re.Pattern[str]], ...]


def _value_word_terms(known: Sequence[Concept]) -> ValueWordTerms:
    """(concept, term, whether the concept is a dev one, pattern) for every value of every
    concept, and the name and paraphrases of every dev concept."""
    out = []
    for c in known:
        dev = is_dev_concept(c.name)
        extra = (c.name.replace("_", " "), *c.paraphrases) if dev else ()
        out += [(c.name, term, dev, _whole_words(term)) for term in (*c.values, *extra)]
    return tuple(out)


DevConceptTerms = tuple[tuple[str, str, re.Pattern[str]], ...]  # concept, term, its pattern


def dev_concept_terms(known: Sequence[Concept]) -> DevConceptTerms:
    """(concept, term, pattern) for the name, paraphrases and values of every dev concept: words
    no training answer may say, since the dev score reads them as never seen."""
    return tuple(
        (concept, term, pattern) for concept, term, dev, pattern in _value_word_terms(known) if dev
    )


def _whole_words(term: str) -> re.Pattern[str]:
    """`term` as whole words, hyphens and spaces alike, with an optional plural ending."""
    words = [re.escape(w) for w in re.split(r"[\s-]+", term.casefold()) if w]
    return re.compile(r"(?<![a-z])" + r"[\s-]+".join(words) + r"(?:s|es)?(?![a-z])")


def value_word_fault(item: str, name: str, value: str, terms: ValueWordTerms) -> str | None:
    """What is wrong with `item` as another way to say `name` = `value`, or None. An item must
    not say its own value (it would teach nothing new), another value of its concept (it would
    contradict the label), a value of another concept (in a domain that holds both, the row's
    label would name only one), or a word of a dev concept (held out of training)."""
    text = item.casefold()
    for concept, term, dev, pattern in terms:
        if not pattern.search(text):
            continue
        if concept == name and term == value:
            return f"the value {term!r} itself"
        if concept == name:
            return f"{term!r}, another value of {name!r}"
        if dev:
            return f"{term!r}, a word of the dev concept {concept!r}, held out of training"
        return f"{term!r}, a value of {concept!r} too"  # a training concept's terms are values
    return None


@cache
def value_words() -> dict[tuple[str, str], ValueWords]:
    return parse_value_words(
        VALUE_WORDS_FILE.read_text(encoding="utf-8"), concepts(), VALUE_WORDS_FILE.name
    )


def is_dev_concept(name: str) -> bool:
    """Whether a concept is held out of training (a fixed share, by hash of its name)."""
    return int(hashlib.sha256(name.encode()).hexdigest(), 16) % DEV_SHARE == 0


def pick(rng: np.random.Generator, items: Sequence[Any]) -> Any:
    return items[int(rng.integers(len(items)))]


@dataclass(frozen=True, slots=True)
class SynthDomain:
    features: tuple[tuple[Concept, tuple[str, ...]], ...]  # concept, the domain's value list
    locations: tuple[tuple[str, str, tuple[str, ...]], ...]  # id, label, paraphrases


ORDINALS = ("first", "second", "third", "fourth", "fifth")


def _layout(rng: np.random.Generator) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    family = int(rng.integers(4))
    if family == 0:  # a vertical stack
        thing = pick(rng, ("rack", "shelf", "drawer", "tier", "level", "compartment", "cupboard"))
        n = int(rng.integers(2, 5))
        out = []
        paras: tuple[str, ...]
        for i in range(n):
            if i == 0:
                word, paras = (
                    "top",
                    (
                        "the highest one",
                        "up top",
                        "the one at the top",
                        f"the upper {thing}",
                        "the top one",
                    ),
                )
            elif i == n - 1:
                word, paras = (
                    "bottom",
                    (
                        "the lowest one",
                        "the one nearest the floor",
                        "down at the bottom",
                        f"the lower {thing}",
                        "the bottom one",
                    ),
                )
            elif n == 3:
                word, paras = (
                    "middle",
                    (
                        "the one in the middle",
                        "the middle one",
                        f"the centre {thing}",
                        "halfway up",
                    ),
                )
            else:
                word, paras = (
                    ORDINALS[i],
                    (
                        f"the {ORDINALS[i]} one",
                        f"{thing} {i + 1}",
                        f"the {ORDINALS[i]} {thing} down",
                    ),
                )
            out.append((f"L{i + 1}", f"{word} {thing}", paras))
        return tuple(out)
    if family == 1:  # side by side
        thing = pick(rng, ("drawer", "bin", "basket", "cupboard", "box", "hook", "side"))
        sides = [
            ("left", ("the left one", "on the left", "the left-hand one")),
            ("right", ("the right one", "on the right", "the right-hand one")),
        ]
        if rng.random() < 0.5:
            sides.insert(1, ("centre", ("the middle one", "the one in the centre", "in between")))
        return tuple((f"L{i + 1}", f"{w} {thing}", p) for i, (w, p) in enumerate(sides))
    if family == 2:  # colour-coded
        thing = pick(rng, ("bin", "basket", "box", "crate", "tub", "bag"))
        colours = list(
            rng.choice(
                ["red", "blue", "green", "yellow", "grey", "white"],
                size=int(rng.integers(2, 5)),
                replace=False,
            )
        )
        return tuple(
            (f"L{i + 1}", f"{c} {thing}", (f"the {c} one", f"in the {c}", f"{c}"))
            for i, c in enumerate(colours)
        )
    places = [
        ("garage shelf", ("out in the garage", "the one in the garage")),
        ("kitchen drawer", ("in the kitchen", "the drawer in the kitchen")),
        ("hall cupboard", ("the cupboard in the hall", "by the front door")),
        ("spare room", ("the spare room", "where the guests sleep")),
        ("sink cupboard", ("under the sink", "next to the sink")),
        ("top of the wardrobe", ("on the wardrobe", "up on the wardrobe")),
        ("desk drawer", ("in the desk", "the drawer of the desk")),
        ("loft", ("up in the attic", "the attic")),
        ("back porch", ("out the back", "on the porch")),
        ("spares box", ("where the spare ones are kept", "with the spares")),
    ]
    return _some_places(rng, places, most=4)


def _some_places(
    rng: np.random.Generator, places: Sequence[tuple[str, tuple[str, ...]]], most: int
) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    """Two to `most` of `places` (label, paraphrases), drawn without repeats, as L1, L2..."""
    chosen = rng.choice(len(places), size=int(rng.integers(2, most + 1)), replace=False)
    return tuple((f"L{i + 1}", places[j][0], places[j][1]) for i, j in enumerate(chosen))


def make_domain(rng: np.random.Generator, pool: Sequence[Concept]) -> SynthDomain:
    n = int(pick(rng, (2, 3, 3, 3, 4, 4, 5)))
    chosen = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    feats = []
    for j in chosen:
        c = pool[int(j)]
        k = int(rng.integers(2, len(c.values) + 1)) if len(c.values) > 2 else 2
        values = tuple(str(v) for v in rng.choice(list(c.values), size=k, replace=False))
        feats.append((c, values))
    return SynthDomain(tuple(feats), _layout(rng))


# Places in a home known by what is kept there or what is next to them: reading "with the
# towels" as the linen cupboard takes knowing what a linen cupboard holds, not matching words.
HOUSEHOLD_PLACES = (
    (
        "linen cupboard",
        ("with the towels and sheets", "where the bedding lives", "the airing cupboard"),
    ),
    ("bread bin", ("where the loaf goes", "with the rolls and bagels", "the bin for bread")),
    ("fruit bowl", ("with the apples and bananas", "in the bowl on the counter", "with the fruit")),
    ("shoe rack", ("with the trainers", "where the boots go", "by the shoes")),
    ("freezer", ("where the ice cream is", "in with the frozen peas", "the coldest place")),
    ("wine rack", ("with the bottles of red", "where the wine goes", "the rack for bottles")),
    ("bookshelf", ("with the novels", "next to the books", "on the shelf with the paperbacks")),
    ("toy box", ("with the kids' toys", "where the lego goes", "in the toy chest")),
    ("garden shed", ("out with the spades and rakes", "down the garden", "in the shed")),
    ("bathroom cabinet", ("next to the toothbrushes", "above the basin", "with the toothpaste")),
    (
        "bedside table",
        ("on the nightstand", "at the bedside", "the little table next to the pillows"),
    ),
    (
        "cutlery drawer",
        ("with the knives and forks", "where the spoons are", "the drawer of cutlery"),
    ),
    (
        "coat hooks",
        ("with the jackets by the door", "where the coats hang", "on a peg in the hall"),
    ),
    (
        "recycling box",
        ("with the empty tins and cans", "where the cardboard goes", "for recycling"),
    ),
    ("spice rack", ("with the cumin and paprika", "where the herbs are", "by the pepper")),
    ("desk tray", ("with the pens and paper", "in the in-tray", "on my desk")),
    ("car boot", ("in the back of the car", "where the spare tyre is", "out in the car")),
    (
        "under the stairs",
        ("in the cupboard below the stairs", "beneath the staircase", "the cubby under the steps"),
    ),
)


def household_places(rng: np.random.Generator) -> tuple[tuple[str, str, tuple[str, ...]], ...]:
    """A layout of two to five household places, each with the paraphrases people use for it."""
    return _some_places(rng, HOUSEHOLD_PLACES, most=5)
