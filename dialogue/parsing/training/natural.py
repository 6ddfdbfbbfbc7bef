"""Answers in people's own words, for the corpus recipes that mix them in (`answers.RECIPES`).

The templated answers of `answers.py` come from a few hundred frames, and a model trained on
them alone learns the frames: it reads "everything but the size" and not "the lot bar the
size". `natural_answers.jsonl` holds features answers written freely, one per line, over the
training concepts only:

    {"object": "chipped mug", "features": {"condition": "damaged", "material": "ceramic"},
     "answer": "mostly that it's seen better days", "mattered": ["condition"],
     "style": "synonym"}

`mattered` is the offered features the answer says mattered ([] for none), or "unclear". Every
feature of the object is offered. The file is loaded and checked line by line (`parse_natural`),
and a line at fault is refused with its number: bad JSON or a repeated key, an unknown or dev
concept (dev concepts are held out of training), a value its concept does not have, a label
outside the offered features, a style its label contradicts, an unknown style, an answer given
twice, or an answer or object name that says a word of a dev concept.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing.training.domains import (
    Concept,
    DevConceptTerms,
    SynthDomain,
    concepts,
    dev_concept_terms,
    is_dev_concept,
)
from dialogue.parsing.training.synth import normalise_answer

NATURAL_ANSWERS_FILE = Path(__file__).with_name("natural_answers.jsonl")

# The styles the writers were asked for; "unclear" answers say no feature at all.
NATURAL_STYLES = frozenset(
    {
        "synonym",
        "value-word",
        "rambling",
        "negation",
        "complement",
        "two-part",
        "self-correction",
        "double-negation",
        "hedge",
        "none",
        "all",
        "unclear",
    }
)
UNCLEAR = "unclear"
# An answer a person types into a chat box, not an essay (the parser's own limit is longer).
MAX_NATURAL_CHARS = 400


@dataclass(frozen=True, slots=True)
class NaturalAnswer:
    object_name: str
    features: tuple[tuple[str, str], ...]  # concept, the object's value, in the file's order
    answer: str
    mattered: tuple[str, ...] | None  # None: the answer says no feature ("unclear")
    style: str

    def expected(self) -> dict[str, Any]:
        """The label in the corpus's form."""
        if self.mattered is None:
            return {"unclear": True}
        return {"features": sorted(self.mattered)}


def _fields(raw: Any) -> tuple[str, dict[str, Any], str, Any, str]:
    if not isinstance(raw, dict):
        raise ValueError(f"expected an object, got {type(raw).__name__}")
    missing = [k for k in ("object", "features", "answer", "mattered", "style") if k not in raw]
    if missing:
        raise ValueError(f"missing {', '.join(missing)}")
    name, features, answer, style = raw["object"], raw["features"], raw["answer"], raw["style"]
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"object must be a non-empty string, got {name!r}")
    if not isinstance(features, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in features.items()
    ):
        raise ValueError(f"features must map concept names to values, got {features!r}")
    if not isinstance(answer, str) or not answer.strip():
        raise ValueError(f"answer must be a non-empty string, got {answer!r}")
    if not isinstance(style, str):
        raise ValueError(f"style must be a string, got {style!r}")
    return name.strip(), features, answer.strip(), raw["mattered"], style


def _no_repeated_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are all different (json keeps the last of a repeated key)."""
    keys = [k for k, _ in pairs]
    repeated = sorted({k for k in keys if keys.count(k) > 1})
    if repeated:
        raise ValueError(f"the key {repeated[0]!r} is given twice")
    return dict(pairs)


def _mattered(mattered: Any, offered: Sequence[str]) -> tuple[str, ...] | None:
    if mattered == UNCLEAR:
        return None
    if not isinstance(mattered, list) or not all(isinstance(m, str) for m in mattered):
        raise ValueError(
            f"mattered must be a list of offered features or 'unclear', got {mattered!r}"
        )
    strays = [m for m in mattered if m not in offered]
    if strays:
        raise ValueError(f"mattered names {strays!r}, which the object does not offer")
    if len(set(mattered)) != len(mattered):
        raise ValueError(f"mattered names a feature twice: {mattered!r}")
    return tuple(mattered)


def natural_answer_fault(
    item: NaturalAnswer, values: Mapping[str, tuple[str, ...]], dev_terms: DevConceptTerms
) -> str | None:
    """What is wrong with `item` as a training answer, or None: `values` are the known concepts'
    values by name, `dev_terms` the dev concepts' words (`dev_concept_terms`)."""
    if not 2 <= len(item.features) <= 5:
        return f"{len(item.features)} features (an object offers 2 to 5)"
    for name, value in item.features:
        if name not in values:
            return f"unknown concept {name!r}"
        if is_dev_concept(name):
            return f"{name!r} is a dev concept, held out of training"
        if value not in values[name]:
            return f"{value!r} is not a value of {name!r} ({', '.join(values[name])})"
    if item.style not in NATURAL_STYLES:
        return f"unknown style {item.style!r}; the styles are {sorted(NATURAL_STYLES)}"
    if len(item.answer) > MAX_NATURAL_CHARS:
        return f"an answer of {len(item.answer)} characters (at most {MAX_NATURAL_CHARS})"
    label_fault = _style_label_fault(item)
    if label_fault:
        return label_fault
    # The object's name is in the prompt too, so neither may say a held-out word.
    for field, text in (("answer", item.answer), ("object", item.object_name)):
        for concept, term, pattern in dev_terms:
            if pattern.search(text.casefold()):
                return (
                    f"the {field} says {term!r}, a word of the dev concept {concept!r}, held "
                    "out of training"
                )
    return None


def _style_label_fault(item: NaturalAnswer) -> str | None:
    """A style that contradicts the label: the styles that say what the label is must agree."""
    offered = {name for name, _ in item.features}
    if (item.style == UNCLEAR) != (item.mattered is None):
        return f"style {item.style!r} with the label {_label(item)}"
    if item.style == "none" and item.mattered:
        return f"style 'none' with the label {_label(item)}"
    if item.style == "all" and set(item.mattered or ()) != offered:
        return f"style 'all' with the label {_label(item)}, not every offered feature"
    return None


def _label(item: NaturalAnswer) -> str:
    return UNCLEAR if item.mattered is None else repr(list(item.mattered))


def parse_natural(
    text: str, known: Sequence[Concept], source: str = "natural answers"
) -> tuple[NaturalAnswer, ...]:
    """One `NaturalAnswer` per JSON line of `text`, each checked (`natural_answer_fault`); the
    first line at fault is refused with its number and what is wrong."""
    out: list[NaturalAnswer] = []
    seen: dict[str, int] = {}
    values = {c.name: c.values for c in known}
    dev_terms = dev_concept_terms(known)
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{source}, line {number}"
        try:
            name, features, answer, mattered, style = _fields(
                json.loads(line, object_pairs_hook=_no_repeated_keys)
            )
            item = NaturalAnswer(
                name,
                tuple(features.items()),
                answer,
                _mattered(mattered, list(features)),
                style,
            )
        except ValueError as exc:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{where}: {exc}") from exc
        fault = natural_answer_fault(item, values, dev_terms)
        if fault:
            raise ValueError(f"{where}: {fault}")
        key = answer_key(item.answer)
        if key in seen:
            raise ValueError(f"{where}: the answer {item.answer!r} is line {seen[key]}'s too")
        seen[key] = number
        out.append(item)
    return tuple(out)


def answer_key(answer: str) -> str:
    """How two answers are told apart: case, spacing and end punctuation aside."""
    return normalise_answer(answer).strip(" .!?,")


@cache
def natural_answers() -> tuple[NaturalAnswer, ...]:
    return parse_natural(
        NATURAL_ANSWERS_FILE.read_text(encoding="utf-8"), concepts(), NATURAL_ANSWERS_FILE.name
    )


@cache
def _concepts_by_name() -> dict[str, Concept]:
    return {c.name: c for c in concepts()}


def natural_domain(rng: np.random.Generator, item: NaturalAnswer, like: SynthDomain) -> SynthDomain:
    """A domain of `item`'s concepts, with `like`'s places: each concept's value list is two or
    more of its values, the object's among them."""
    feats = []
    for name, value in item.features:
        c = _concepts_by_name()[name]
        others = [v for v in c.values if v != value]
        k = int(rng.integers(1, len(others) + 1))
        chosen = [str(v) for v in rng.choice(others, size=k, replace=False)]
        feats.append((c, tuple(sorted([value, *chosen], key=c.values.index))))
    return SynthDomain(tuple(feats), like.locations)


class NaturalDeck:
    """The natural answers in a seeded order, dealt one at a time and shuffled again once all
    have been dealt, so a corpus uses each before it repeats any."""

    def __init__(self, rng: np.random.Generator, items: Sequence[NaturalAnswer]) -> None:
        if not items:
            raise ValueError("no natural answers to deal")
        self._rng = rng
        self._items = tuple(items)
        self._order: list[int] = []

    def deal(self) -> NaturalAnswer:
        if not self._order:
            self._order = [int(i) for i in self._rng.permutation(len(self._items))]
        return self._items[self._order.pop(0)]
