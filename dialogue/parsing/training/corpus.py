"""The fine-tuning corpus: answers over many made-up domains, in many styles, with their labels.

Domains are drawn by `domains.py` from the attribute concepts in `concepts.txt` (name |
paraphrases | values) and from location layouts (racks, shelves, drawers, bins... with
top/bottom, left/right, ordinal and colour words, and household places known by what is kept
there). `answers.py` writes the answers in many styles: terse, chatty, typos, hedges, negation
and double negation, complements ("all of it except X", "the remaining two"), none/all,
self-corrections (once or twice over), features dismissed before the real reason, each feature
asked and answered in turn, another object's reason set against this one's, value words (some
not in the domain's value list), two-part answers, rambling, a little non-English and unclear or
hostile ones (always labelled unclear). From recipe 2 (`answers.RECIPES`), values are also said in
other words (`value_words.txt`: "it's runny" for liquid) and after an article ("a glass one").
In recipe 4, a share of the features rows are answers people wrote in their own words
(`natural.py`, `natural_answers.jsonl`), over the training concepts only.

Held out, three ways:
- a share of the concepts (`is_dev_concept`) never appears in training rows; dev rows use only
  those, so the dev score measures generalisation to unseen concepts;
- no answer of an eval set (`evals/datasets/*.jsonl`), nor of the hand-written dev set
  (`evals/dev/*.jsonl`), is ever emitted (`held_out_answers`);
- no row mentions a word of the eval sets' held-out concepts (`unseen_concepts.json`), checked on
  every row at generation time.

This module is separate from `evals/answer_writer.py` and from every eval set; it reads the eval
files as data and imports nothing from `evals`.

    python -m dialogue.parsing.training.corpus --n 4000 --seed 0 --out runs/corpus.jsonl
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Mapping
from dataclasses import replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing.training.answers import (
    RECIPES,
    confirm_answer,
    feature_answer,
    location_answer,
)
from dialogue.parsing.training.domains import (
    Concept,
    SynthDomain,
    concepts,
    household_places,
    is_dev_concept,
    make_domain,
    pick,
)
from dialogue.parsing.training.natural import NaturalDeck, natural_answers, natural_domain
from dialogue.parsing.training.phrases import CONFIRM_TEXTS, NOUNS
from dialogue.parsing.training.synth import (
    HELD_OUT_DIR,
    held_out_answers,
    normalise_answer,
    rows_hash,
)

# Share of domains whose places are household ones (the phrasing corpus, which shares the
# domain maker, keeps its own layouts).
HOUSEHOLD_SHARE = 0.2
# Share of rows that ask which features mattered (the rest ask yes/no or where it goes).
FEATURES_SHARE = 0.55

__all__ = [
    "RECIPES",
    "Concept",
    "SynthDomain",
    "concepts",
    "corpus_hash",
    "generate_corpus",
    "held_out_concept_pattern",
    "is_dev_concept",
    "make_domain",
    "manifest_recipe",
    "pick",
]


@cache
def held_out_concept_pattern(folder: Path = HELD_OUT_DIR) -> re.Pattern[str] | None:
    """Whole-word pattern of every word of the eval sets' held-out concepts."""
    path = folder / "unseen_concepts.json"
    if not path.is_file():
        return None
    raw = json.loads(path.read_text(encoding="utf-8"))
    terms: list[str] = []
    for key, features in raw.items():
        if key.startswith("_"):
            continue
        for name, words in features.items():
            terms += [name, *words]
    alts = []
    for term in terms:
        words = [re.escape(w) for w in re.split(r"[\s_-]+", term.strip()) if w]
        alts.append(r"[\s_-]+".join(words))
    return re.compile(r"(?<![a-z0-9])(?:" + "|".join(alts) + r")(?![a-z0-9])", re.IGNORECASE)


def typo(rng: np.random.Generator, text: str) -> str:
    """One or two keyboard slips: a dropped, doubled or swapped letter."""
    chars = list(text)
    for _ in range(int(rng.integers(1, 3))):
        letters = [i for i, ch in enumerate(chars) if ch.isalpha()]
        if len(letters) < 4:
            break
        i = letters[int(rng.integers(len(letters)))]
        op = int(rng.integers(3))
        if op == 0:
            del chars[i]
        elif op == 1:
            chars.insert(i, chars[i])
        elif i + 1 < len(chars):
            chars[i], chars[i + 1] = chars[i + 1], chars[i]
    return "".join(chars)


def surface(rng: np.random.Generator, text: str) -> str:
    """Casing, punctuation and the odd typo, as people type."""
    r = rng.random()
    if r < 0.15:
        text = typo(rng, text)
    r = rng.random()
    if r < 0.25:
        text = text[:1].upper() + text[1:]
    elif r < 0.3:
        text = text.upper()
    r = rng.random()
    if r < 0.15:
        text += "."
    elif r < 0.22:
        text += "!"
    elif r < 0.27:
        text += "?"
    return text


def _base(dom: SynthDomain, name: str, obj: dict[str, str]) -> dict[str, Any]:
    return {
        "object": {"name": name, "features": obj},
        "feature_values": {c.name: list(values) for c, values in dom.features},
        "locations": [[i, label] for i, label, _ in dom.locations],
    }


def _natural_row(rng: np.random.Generator, dom: SynthDomain, deck: NaturalDeck) -> dict[str, Any]:
    """A features row whose answer a person wrote (`natural.py`), in a domain of its concepts
    with `dom`'s places; every feature of the object is offered."""
    item = deck.deal()
    obj = dict(item.features)
    question = {"kind": "features", "features": list(obj)}
    # No `surface` pass: a person wrote the answer, typos and casing included.
    return {
        **_base(natural_domain(rng, item, dom), item.object_name, obj),
        "question": question,
        "answer": item.answer,
        "expected": item.expected(),
        "style": f"natural-{item.style}",
    }


def _row(
    rng: np.random.Generator, dom: SynthDomain, recipe: int, deck: NaturalDeck | None = None
) -> dict[str, Any]:
    obj = {c.name: str(pick(rng, values)) for c, values in dom.features}
    first = next(iter(obj.values()))
    noun = str(pick(rng, NOUNS))
    name = f"{first.replace('-', ' ')} {noun}" if rng.random() < 0.7 else noun
    base = _base(dom, name, obj)
    kind = rng.random()
    # Recipe 1's draw is pinned, so the natural answers' draw comes only in recipes with them.
    if deck is not None and kind < FEATURES_SHARE and rng.random() < RECIPES[recipe].natural_share:
        return _natural_row(rng, dom, deck)
    if kind < FEATURES_SHARE:
        n = len(dom.features)
        offered = list(range(n))
        if n > 2 and rng.random() < 0.2:
            offered = sorted(int(i) for i in rng.choice(n, size=2, replace=False))
        text, expected, style = feature_answer(rng, dom, obj, offered, RECIPES[recipe])
        question: dict[str, Any] = {
            "kind": "features",
            "features": [dom.features[i][0].name for i in offered],
        }
    elif kind < 0.75:
        c, _ = dom.features[int(rng.integers(len(dom.features)))]
        label = dom.locations[int(rng.integers(len(dom.locations)))][1]
        q = str(pick(rng, CONFIRM_TEXTS)).format(
            value=obj[c.name], label=label, obj=name, feature=c.name.replace("_", " ")
        )
        text, expected, style = confirm_answer(rng, dom, label)
        question = {"kind": "confirm", "text": q}
    else:
        text, expected, style = location_answer(rng, dom)
        question = {"kind": "location", "locations": {i: lb for i, lb, _ in dom.locations}}
    if style not in ("hostile", "gibberish", "machine"):
        text = surface(rng, text)
    return {**base, "question": question, "answer": text, "expected": expected, "style": style}


def generate_corpus(
    n: int,
    rng: np.random.Generator,
    *,
    dev: bool = False,
    held_out: frozenset[str] | None = None,
    recipe: int = 1,
) -> list[dict[str, Any]]:
    """`n` labelled answers written by `recipe` (`RECIPES`); `dev` draws only held-out
    concepts, else only training ones."""
    if recipe not in RECIPES:
        raise ValueError(f"unknown corpus recipe {recipe!r}; the recipes are {sorted(RECIPES)}")
    pool = [c for c in concepts() if is_dev_concept(c.name) == dev]
    skip = held_out_answers() if held_out is None else held_out
    banned = held_out_concept_pattern()
    # Natural answers are over training concepts, so dev rows never take them.
    deck = (
        NaturalDeck(rng, natural_answers()) if RECIPES[recipe].natural_share and not dev else None
    )
    rows: list[dict[str, Any]] = []
    attempts = 0
    while len(rows) < n:
        attempts += 1
        if attempts > 50 * n + 100:
            raise RuntimeError(f"could not draw {n} rows clear of the held-out answers")
        dom = make_domain(rng, pool)
        if rng.random() < HOUSEHOLD_SHARE:
            dom = replace(dom, locations=household_places(rng))
        row = _row(rng, dom, recipe, deck)
        if normalise_answer(row["answer"]) in skip:
            continue
        if banned is not None and banned.search(json.dumps(row)):
            continue
        rows.append(row)
    return rows


def manifest_recipe(manifest: Mapping[str, Any]) -> int:
    """The corpus recipe an adapter was trained on, by its manifest: those from before recipes
    record none, and were recipe 1."""
    return int(manifest.get("corpus_recipe", 1))


# The corpus's rows are hashed as the calibration's templated rows are: one function, so a
# manifest's corpus_sha256 and a calibration's synth_sha256 mean the same thing.
corpus_hash = rows_hash


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dialogue.parsing.training.corpus")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dev", action="store_true", help="draw the held-out (dev) concepts")
    ap.add_argument("--corpus-recipe", type=int, default=1, choices=sorted(RECIPES))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    rows = generate_corpus(
        args.n, np.random.default_rng(args.seed), dev=args.dev, recipe=args.corpus_recipe
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    print(f"{len(rows)} rows written to {args.out} (sha256 {corpus_hash(rows)[:12]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
