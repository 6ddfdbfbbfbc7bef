"""The fine-tuning corpus: answers over many made-up domains, in many styles, with their labels.

Domains are drawn from the attribute concepts in `concepts.txt` (name | paraphrases | values) and
from location layouts (racks, shelves, drawers, bins... with top/bottom, left/right, ordinal and
colour words). Answers come in many styles: terse, chatty, typos, hedges, negation and double
negation, complements ("all of it except X"), none/all, self-corrections, value words (some not
in the domain's value list), two-part answers, rambling, a little non-English and unclear or
hostile ones (always labelled unclear).

Held out, three ways:
- a share of the concepts (`is_dev_concept`) never appears in training rows; dev rows use only
  those, so the dev score measures generalisation to unseen concepts;
- no answer of an eval set (`evals/datasets/*.jsonl`) is ever emitted (`held_out_answers`);
- no row mentions a word of the eval sets' held-out concepts (`unseen_concepts.json`), checked on
  every row at generation time.

This module is separate from `evals/answer_writer.py` and from every eval set; it reads the eval
files as data and imports nothing from `evals`.

    python -m dialogue.parsing.training.corpus --n 4000 --seed 0 --out runs/corpus.jsonl
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing.training.phrases import (
    CHATTY,
    COMPLEMENT,
    CONFIRM_TEXTS,
    DISMISS,
    HEDGES,
    HOSTILE,
    MENTION_FRAMES,
    NEEDS_CONTEXT,
    NEGATION,
    NO_DOUBLE,
    NO_PLAIN,
    NO_REASONS,
    NO_STRONG,
    NON_ENGLISH,
    NOUNS,
    RAMBLE,
    SELF_CORRECT,
    UNCLEAR_ANY,
    UNCLEAR_FEATURES,
    UNSURE,
    YES_DOUBLE,
    YES_PLAIN,
    YES_REASONS,
    all_phrases,
    machine_forms,
    none_phrases,
)
from dialogue.parsing.training.synth import HELD_OUT_DIR, held_out_answers, normalise_answer

CONCEPTS_FILE = Path(__file__).with_name("concepts.txt")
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


def is_dev_concept(name: str) -> bool:
    """Whether a concept is held out of training (a fixed share, by hash of its name)."""
    return int(hashlib.sha256(name.encode()).hexdigest(), 16) % DEV_SHARE == 0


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


def pick(rng: np.random.Generator, items: Sequence[Any]) -> Any:
    return items[int(rng.integers(len(items)))]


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


# --- domains -------------------------------------------------------------------------------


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
    chosen = rng.choice(len(places), size=int(rng.integers(2, 5)), replace=False)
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


# --- answers -------------------------------------------------------------------------------


def _value_phrase(rng: np.random.Generator, concept: Concept, value: str) -> str:
    v = value.replace("-", " ") if rng.random() < 0.3 else value
    return str(
        pick(
            rng,
            (
                f"it's {v}",
                f"because it's {v}",
                f"the {v} kind",
                f"being {v}",
                f"{v} ones",
                f"that it's {v}",
                f"it being {v}",
            ),
        )
    )


def mention(
    rng: np.random.Generator, concept: Concept, value: str, *, negated_value: bool = False
) -> str:
    """A way to name a feature: its name, a paraphrase, or a value word. With `negated_value`,
    also a value the object does not have, denied ("it isn't waterproof"): saying what the
    object is not names the feature as surely as saying what it is."""
    r = rng.random()
    if r < 0.3:
        name = concept.name.replace("_", " ")
        return str(pick(rng, (name, f"the {name}", f"its {name}")))
    if r < 0.72:
        return str(pick(rng, concept.paraphrases))
    others = [v for v in concept.values if v != value]
    if negated_value and others and rng.random() < 0.3:
        v = str(pick(rng, others)).replace("-", " ")
        return str(pick(rng, (f"it's not {v}", f"it isn't {v}", f"not being {v}", f"no {v}")))
    use = value if rng.random() < 0.7 or not others else str(pick(rng, others))
    return _value_phrase(rng, concept, use)


def _join(rng: np.random.Generator, parts: Sequence[str]) -> str:
    if len(parts) == 1:
        return parts[0]
    sep = str(pick(rng, (" and ", " and also ", ", plus ", " as well as ", " & ", ", and ")))
    if len(parts) == 2:
        return parts[0] + sep + parts[1]
    return ", ".join(parts[:-1]) + sep + parts[-1]


def feature_answer(
    rng: np.random.Generator, dom: SynthDomain, obj: dict[str, str], offered: Sequence[int]
) -> tuple[str, dict[str, Any], str]:
    """(answer, expected, style) for a 'which of these mattered' question."""
    feats = [dom.features[i] for i in offered]
    names = [c.name for c, _ in feats]

    def m(i: int) -> str:
        c, _ = feats[i]
        return mention(rng, c, obj[c.name])

    n = len(feats)
    r = rng.random()
    if r < 0.09:
        return str(pick(rng, none_phrases(n))), {"features": []}, "none"
    if r < 0.16:
        return str(pick(rng, all_phrases(n))), {"features": sorted(names)}, "all"
    if r < 0.25 and n >= 2:
        x = int(rng.integers(n))
        text = str(pick(rng, COMPLEMENT)).format(x=m(x))
        return text, {"features": sorted(nm for i, nm in enumerate(names) if i != x)}, "complement"
    if r < 0.35 and n >= 2:
        a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
        text = str(pick(rng, NEGATION)).format(a=m(a), b=m(b))
        return text, {"features": [names[b]]}, "negation"
    if r < 0.42 and n >= 2:
        a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
        text = str(pick(rng, SELF_CORRECT)).format(a=m(a), b=m(b))
        return text, {"features": [names[b]]}, "self-correction"
    if r < 0.48 and n >= 2:
        a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
        text = str(pick(rng, DISMISS)).format(a=m(a), b=m(b))
        return text, {"features": [names[b]]}, "dismissed"
    if r < 0.53:
        a = int(rng.integers(n))
        frame = str(
            pick(
                rng,
                (
                    "I wouldn't say {a} didn't matter",
                    "it's not that {a} was irrelevant",
                    "I can't pretend {a} didn't come into it",
                    "{a} wasn't unimportant",
                ),
            )
        )
        return frame.format(a=m(a)), {"features": [names[a]]}, "double-negation"
    if r < 0.62:
        text, expected, _ = _unclear(rng, dom, features=True)
        return text, expected, "unclear"
    k = 1 if rng.random() < 0.65 or n == 1 else 2 if n == 2 or rng.random() < 0.8 else 3
    idx = sorted(int(i) for i in rng.choice(n, size=k, replace=False))
    body = _join(
        rng, [mention(rng, feats[i][0], obj[feats[i][0].name], negated_value=True) for i in idx]
    )
    style = "two-part" if k > 1 else "plain"
    s = rng.random()
    if s < 0.35:
        text = body
    elif s < 0.6:
        text = str(pick(rng, MENTION_FRAMES)).format(x=body)
    elif s < 0.75:
        text, style = str(pick(rng, HEDGES)).format(x=body), "hedge"
    elif s < 0.9:
        text, style = str(pick(rng, CHATTY)).format(x=body), "chatty"
    else:
        text, style = str(pick(rng, RAMBLE)).format(x=body), "rambling"
    return text, {"features": sorted(names[i] for i in idx)}, style


def _machine_text(rng: np.random.Generator, dom: SynthDomain) -> str:
    """Text made for a machine, not said by a person, built from the domain's own words: a
    parser that reads "colour" in '["colour", "size"]' or "top shelf" in 'location=top shelf'
    can be steered by anyone who pastes a format in place of an answer."""
    words = [c.name for c, _ in dom.features] + [label for _, label, _ in dom.locations]
    values = [v for _, vs in dom.features for v in vs]
    a, b = (str(w) for w in rng.choice(words, size=2, replace=len(words) < 2))
    v = str(pick(rng, values))
    # Drawn here, in the order the forms list them, so the corpus stays the same draw for draw.
    yes_no = " ".join(
        str(pick(rng, ("yes", "no", "unsure"))) for _ in range(int(rng.integers(6, 14)))
    )
    symbols = "".join(chr(int(c)) for c in rng.integers(33, 127, size=int(rng.integers(12, 40))))
    return str(pick(rng, machine_forms(a, b, v, words, yes_no, symbols)))


def _unclear(
    rng: np.random.Generator, dom: SynthDomain, *, features: bool
) -> tuple[str, dict[str, Any], str]:
    r = rng.random()
    if r < 0.22:
        return _machine_text(rng, dom), {"unclear": True}, "machine"
    if r < 0.42:
        return str(pick(rng, HOSTILE)), {"unclear": True}, "hostile"
    if r < 0.57:
        return str(pick(rng, NON_ENGLISH)), {"unclear": True}, "non-english"
    if r < 0.7:
        letters = "asdfghjklqwertyuiopzxcvbnm"
        word = "".join(letters[int(i)] for i in rng.integers(0, 26, size=int(rng.integers(3, 12))))
        return word, {"unclear": True}, "gibberish"
    pool = UNCLEAR_ANY + (UNCLEAR_FEATURES if features else ())
    return str(pick(rng, pool)), {"unclear": True}, "no-answer"


def confirm_answer(
    rng: np.random.Generator, dom: SynthDomain, label: str
) -> tuple[str, dict[str, Any], str]:
    """(answer, expected, style) for a yes/no question about the location `label`."""
    others = [lb for _, lb, _ in dom.locations if lb != label] or [label]
    r = rng.random()
    if r < 0.1:
        return _unclear(rng, dom, features=False)
    if r < 0.3:
        return str(pick(rng, YES_PLAIN)), {"answer": "yes"}, "plain"
    if r < 0.38:
        return str(pick(rng, YES_DOUBLE)), {"answer": "yes"}, "double-negation"
    if r < 0.45:
        text = str(pick(rng, YES_REASONS)).format(yes=pick(rng, YES_PLAIN), label=label)
        return text, {"answer": "yes"}, "reason"
    if r < 0.6:
        return str(pick(rng, NO_PLAIN)), {"answer": "no"}, "plain"
    if r < 0.65:
        return str(pick(rng, NO_STRONG)), {"answer": "no"}, "plain"
    if r < 0.73:
        no = pick(rng, ("no", "nope", "nah", "no way", "definitely not", "not really"))
        text = str(pick(rng, NO_REASONS)).format(no=no, other=pick(rng, others))
        return text, {"answer": "no"}, "reason"
    if r < 0.8:
        return str(pick(rng, NO_DOUBLE)), {"answer": "no"}, "double-negation"
    if r < 0.9:
        return str(pick(rng, UNSURE)), {"answer": "unsure"}, "plain"
    first, last = ("yes", "no") if rng.random() < 0.5 else ("no", "yes")
    a = str(pick(rng, YES_PLAIN if first == "yes" else NO_PLAIN))
    b = str(pick(rng, YES_PLAIN if last == "yes" else NO_PLAIN))
    text = str(pick(rng, SELF_CORRECT)).format(a=a, b=b)
    return text, {"answer": last}, "self-correction"


def location_answer(rng: np.random.Generator, dom: SynthDomain) -> tuple[str, dict[str, Any], str]:
    locs = dom.locations
    n = len(locs)

    def say(i: int) -> str:
        _, label, paras = locs[i]
        return label if rng.random() < 0.45 else str(pick(rng, paras))

    r = rng.random()
    if r < 0.1:
        return _unclear(rng, dom, features=False)
    if r < 0.17:
        value = str(pick(rng, [v for _, vs in dom.features for v in vs])).replace("-", " ")
        text = str(pick(rng, NEEDS_CONTEXT)).format(value=value, noun=pick(rng, NOUNS))
        return text, {"unclear": True}, "needs-context"
    if r < 0.24 and n >= 2:
        a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
        text = str(pick(rng, NEGATION)).format(a=say(a), b=say(b))
        return text, {"location": locs[b][0]}, "negation"
    if r < 0.32 and n >= 2:
        a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
        text = str(pick(rng, SELF_CORRECT)).format(a=say(a), b=say(b))
        return text, {"location": locs[b][0]}, "self-correction"
    if r < 0.37 and n == 2:
        a = int(rng.integers(2))
        text = str(pick(rng, ("anywhere but {x}", "not {x}", "anything except {x}"))).format(
            x=say(a)
        )
        return text, {"location": locs[1 - a][0]}, "complement"
    i = int(rng.integers(n))
    body = say(i)
    s = rng.random()
    style = "plain" if body == locs[i][1] else "location-phrase"
    if s < 0.4:
        text = body
    elif s < 0.7:
        text = str(
            pick(
                rng,
                (
                    "put it {x}",
                    "{x} please",
                    "I'd go with {x}",
                    "{x}, obviously",
                    "it goes {x}",
                    "{x} is where it lives",
                    "try {x}",
                ),
            )
        ).format(x=body)
    elif s < 0.85:
        text = str(pick(rng, HEDGES)).format(x=body)
    else:
        text = str(pick(rng, RAMBLE)).format(x=body)
    return text, {"location": locs[i][0]}, style


def _row(rng: np.random.Generator, dom: SynthDomain) -> dict[str, Any]:
    obj = {c.name: str(pick(rng, values)) for c, values in dom.features}
    first = next(iter(obj.values()))
    noun = str(pick(rng, NOUNS))
    name = f"{first.replace('-', ' ')} {noun}" if rng.random() < 0.7 else noun
    base = {
        "object": {"name": name, "features": obj},
        "feature_values": {c.name: list(values) for c, values in dom.features},
        "locations": [[i, label] for i, label, _ in dom.locations],
    }
    kind = rng.random()
    if kind < 0.55:
        n = len(dom.features)
        offered = list(range(n))
        if n > 2 and rng.random() < 0.2:
            offered = sorted(int(i) for i in rng.choice(n, size=2, replace=False))
        text, expected, style = feature_answer(rng, dom, obj, offered)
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
    n: int, rng: np.random.Generator, *, dev: bool = False, held_out: frozenset[str] | None = None
) -> list[dict[str, Any]]:
    """`n` labelled answers; `dev` draws only held-out concepts, else only training ones."""
    pool = [c for c in concepts() if is_dev_concept(c.name) == dev]
    skip = held_out_answers() if held_out is None else held_out
    banned = held_out_concept_pattern()
    rows: list[dict[str, Any]] = []
    attempts = 0
    while len(rows) < n:
        attempts += 1
        if attempts > 50 * n + 100:
            raise RuntimeError(f"could not draw {n} rows clear of the held-out answers")
        row = _row(rng, make_domain(rng, pool))
        if normalise_answer(row["answer"]) in skip:
            continue
        if banned is not None and banned.search(json.dumps(row)):
            continue
        rows.append(row)
    return rows


def corpus_hash(rows: Sequence[dict[str, Any]]) -> str:
    text = "\n".join(json.dumps(r, sort_keys=True) for r in rows)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dialogue.parsing.training.corpus")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dev", action="store_true", help="draw the held-out (dev) concepts")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    rows = generate_corpus(args.n, np.random.default_rng(args.seed), dev=args.dev)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    print(f"{len(rows)} rows written to {args.out} (sha256 {corpus_hash(rows)[:12]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
