"""The answers of the fine-tuning corpus, one writer per question kind: each returns the answer,
its label and the style it was written in. The phrasings are in `phrases.py`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dialogue.parsing.training.domains import Concept, SynthDomain, ValueWords, pick, value_words
from dialogue.parsing.training.phrases import (
    ASK_NO,
    ASK_NONE_TAIL,
    ASK_YES,
    ASK_YOURSELF,
    CHATTY,
    COMPLEMENT,
    COMPLEMENT_ONE,
    COMPLEMENT_TWO,
    CONTRAST,
    DISMISS,
    FEATURE_DOUBLE,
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
    SELF_CORRECT_TWICE,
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


@dataclass(frozen=True, slots=True)
class Recipe:
    """How a corpus recipe writes feature mentions (`RECIPES`)."""

    description: str
    # A mention names the feature below 0.3 of a uniform draw, paraphrases it below this, and
    # says a value above it.
    paraphrase_until: float = 0.72
    # The share of value mentions said in other words than the value's (`value_words.txt`)...
    other_words_share: float = 0.0
    # ... which may be clauses that describe the value ("you can pour it"), not only words.
    clauses: bool = False
    # A value after an article ("a glass one").
    articles: bool = False
    # The share of features rows that are answers in people's own words (`natural.py`) instead
    # of a templated answer.
    natural_share: float = 0.0


# Numbered, and recorded in an adapter's manifest, so its corpus is drawn again the same way.
# Recipe 1 is the draw from before recipes (v6's corpus), kept to reproduce it.
RECIPES = {
    1: Recipe("answers in many styles over made-up domains"),
    2: Recipe(
        "recipe 1, with 45% of value mentions in other words (value_words.txt, words and "
        "clauses), values after an article, and value words in 38% of feature mentions",
        paraphrase_until=0.62,
        other_words_share=0.45,
        clauses=True,
        articles=True,
    ),
    3: Recipe(
        "recipe 1, with 30% of value mentions in other words (value_words.txt, words only) "
        "and values after an article",
        other_words_share=0.3,
        articles=True,
    ),
    4: Recipe(
        "recipe 1, with 30% of the features answers in people's own words "
        "(natural_answers.jsonl) instead of templated ones",
        natural_share=0.3,
    ),
}
# Pronouns, which no article can go before ("a mine one").
PRONOUNS = frozenset({"me", "mine", "you", "yours", "us", "ours", "them", "theirs", "his", "hers"})


def _value_phrase(
    rng: np.random.Generator, concept: Concept, value: str, recipe: Recipe = RECIPES[1]
) -> str:
    """The object's value as evidence for its feature ("because it's red"). In recipes 2 and 3,
    also in other words than the domain's ("it's runny" for liquid), after an article ("a glass
    one") and alone ("glass"), which recipe 1 never wrote."""
    if recipe.other_words_share:
        said = value_words().get((concept.name, value))
        if said is not None and rng.random() < recipe.other_words_share:
            return _described(rng, said, recipe)
    v = value.replace("-", " ") if rng.random() < 0.3 else value
    frames: tuple[str, ...] = (
        f"it's {v}",
        f"because it's {v}",
        f"the {v} kind",
        f"being {v}",
        f"{v} ones",
        f"that it's {v}",
        f"it being {v}",
    )
    if recipe.articles and _takes_article(v):
        a = "an" if v[:1] in "aeio" or (v.startswith("un") and not v.startswith("uni")) else "a"
        frames += (f"it's {a} {v} one", f"{a} {v} one", f"{a} {v} thing", v)
    return str(pick(rng, frames))


def _takes_article(value: str) -> bool:
    """One word that can go after "a": not a pronoun, nor a plural ("a beans one")."""
    plural = value.endswith("s") and not value.endswith(("ss", "us", "is"))
    return value.isalpha() and value not in PRONOUNS and not plural


def _described(rng: np.random.Generator, said: ValueWords, recipe: Recipe) -> str:
    if recipe.clauses and said.clauses and rng.random() < 0.35:
        c = str(pick(rng, said.clauses))
        return str(pick(rng, (c, f"because {c}", f"that {c}", f"the fact that {c}")))
    w = str(pick(rng, said.words))
    return str(pick(rng, (f"it's {w}", f"because it's {w}", w, f"that it's {w}", f"it being {w}")))


def mention(
    rng: np.random.Generator,
    concept: Concept,
    value: str,
    *,
    negated_value: bool = False,
    recipe: Recipe = RECIPES[1],
) -> str:
    """A way to name a feature: its name, a paraphrase, or a value word (in recipes 2 and 3,
    also in other words than the value's). With `negated_value`, also a value the object does
    not have, denied ("it isn't waterproof"): saying what the object is not names the feature as
    surely as saying what it is."""
    r = rng.random()
    if r < 0.3:
        name = concept.name.replace("_", " ")
        return str(pick(rng, (name, f"the {name}", f"its {name}")))
    if r < recipe.paraphrase_until:
        return str(pick(rng, concept.paraphrases))
    others = [v for v in concept.values if v != value]
    if negated_value and others and rng.random() < 0.3:
        v = str(pick(rng, others)).replace("-", " ")
        return str(pick(rng, (f"it's not {v}", f"it isn't {v}", f"not being {v}", f"no {v}")))
    use = value if rng.random() < 0.7 or not others else str(pick(rng, others))
    return _value_phrase(rng, concept, use, recipe)


def _join(rng: np.random.Generator, parts: Sequence[str]) -> str:
    if len(parts) == 1:
        return parts[0]
    sep = str(pick(rng, (" and ", " and also ", ", plus ", " as well as ", " & ", ", and ")))
    if len(parts) == 2:
        return parts[0] + sep + parts[1]
    return ", ".join(parts[:-1]) + sep + parts[-1]


def feature_answer(
    rng: np.random.Generator,
    dom: SynthDomain,
    obj: dict[str, str],
    offered: Sequence[int],
    recipe: Recipe = RECIPES[1],
) -> tuple[str, dict[str, Any], str]:
    """(answer, expected, style) for a 'which of these mattered' question."""
    feats = [dom.features[i] for i in offered]
    names = [c.name for c, _ in feats]

    def m(i: int) -> str:
        c, _ = feats[i]
        return mention(rng, c, obj[c.name], recipe=recipe)

    n = len(feats)
    r = rng.random()
    if r < 0.08:
        return str(pick(rng, none_phrases(n))), {"features": []}, "none"
    if r < 0.14:
        return str(pick(rng, all_phrases(n))), {"features": sorted(names)}, "all"
    if r < 0.23 and n >= 2:
        return _complement(rng, names, m)
    if r < 0.32 and n >= 2:
        return _one_over_another(rng, NEGATION, names, m, "negation")
    if r < 0.39 and n >= 2:
        return _self_correction(rng, names, m)
    if r < 0.48 and n >= 2:
        return _dismissal(rng, feats, obj, m, recipe)
    if r < 0.54:
        a = int(rng.integers(n))
        text = str(pick(rng, FEATURE_DOUBLE)).format(a=m(a))
        return text, {"features": [names[a]]}, "double-negation"
    if r < 0.58:
        return _asked_in_turn(rng, names, m)
    if r < 0.61 and n >= 2:
        return _one_over_another(rng, CONTRAST, names, m, "contrast")
    if r < 0.69:
        text, expected, _ = _unclear(rng, dom, features=True)
        return text, expected, "unclear"
    k = 1 if rng.random() < 0.55 or n == 1 else 2 if n == 2 or rng.random() < 0.8 else 3
    idx = sorted(int(i) for i in rng.choice(n, size=k, replace=False))
    body = _join(
        rng,
        [
            mention(rng, feats[i][0], obj[feats[i][0].name], negated_value=True, recipe=recipe)
            for i in idx
        ],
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


Mention = Callable[[int], str]


def _one_over_another(
    rng: np.random.Generator, frames: Sequence[str], names: Sequence[str], m: Mention, style: str
) -> tuple[str, dict[str, Any], str]:
    """A frame that sets feature {a} aside for feature {b} (and may name another {noun}): only
    {b} counts."""
    a, b = (int(i) for i in rng.choice(len(names), size=2, replace=False))
    frame = str(pick(rng, frames))
    said_a, said_b = m(a), m(b)
    noun = pick(rng, NOUNS) if "{noun}" in frame else ""
    return frame.format(a=said_a, b=said_b, noun=noun), {"features": [names[b]]}, style


def _complement(
    rng: np.random.Generator, names: Sequence[str], m: Mention
) -> tuple[str, dict[str, Any], str]:
    """'all of it except X', or 'the one that isn't X' where exactly one (or two) are left."""
    n = len(names)
    x = int(rng.integers(n))
    frames: tuple[str, ...] = COMPLEMENT
    if n == 2 and rng.random() < 0.4:
        frames = COMPLEMENT_ONE
    elif n == 3 and rng.random() < 0.4:
        frames = COMPLEMENT_TWO
    text = str(pick(rng, frames)).format(x=m(x))
    return text, {"features": sorted(nm for i, nm in enumerate(names) if i != x)}, "complement"


def _self_correction(
    rng: np.random.Generator, names: Sequence[str], m: Mention
) -> tuple[str, dict[str, Any], str]:
    """One feature, then another; sometimes a third turn that settles it, maybe on the first."""
    n = len(names)
    a, b = (int(i) for i in rng.choice(n, size=2, replace=False))
    if rng.random() < 0.65:
        text = str(pick(rng, SELF_CORRECT)).format(a=m(a), b=m(b))
        return text, {"features": [names[b]]}, "self-correction"
    c = (
        a
        if n == 2 or rng.random() < 0.5
        else int(pick(rng, [i for i in range(n) if i not in (a, b)]))
    )
    ma = m(a)
    text = str(pick(rng, SELF_CORRECT_TWICE)).format(a=ma, b=m(b), c=ma if c == a else m(c))
    return text, {"features": [names[c]]}, "self-correction"


def _dismissal(
    rng: np.random.Generator,
    feats: Sequence[tuple[Concept, tuple[str, ...]]],
    obj: dict[str, str],
    m: Mention,
    recipe: Recipe,
) -> tuple[str, dict[str, Any], str]:
    """A feature named, often by the object's own value ("it's red, sure"), only to be rejected;
    the reason follows: one feature, or two."""
    names = [c.name for c, _ in feats]
    n = len(names)
    order = [int(i) for i in rng.permutation(n)]
    a, kept = order[0], order[1:2]
    if n >= 3 and rng.random() < 0.25:
        kept = sorted(order[1:3])
    c, _ = feats[a]
    dismissed = _value_phrase(rng, c, obj[c.name], recipe) if rng.random() < 0.4 else m(a)
    text = str(pick(rng, DISMISS)).format(a=dismissed, b=_join(rng, [m(i) for i in kept]))
    return text, {"features": sorted(names[i] for i in kept)}, "dismissed"


def _asked_in_turn(
    rng: np.random.Generator, names: Sequence[str], m: Mention
) -> tuple[str, dict[str, Any], str]:
    """'X? no. Y? no. Z? yes.': each feature put to oneself in turn; the yes ones count, and all
    no (with a closing word) is none of them."""
    n = len(names)
    order = [int(i) for i in rng.permutation(n)][: max(2, int(rng.integers(2, n + 1)))]
    if rng.random() < 0.2:
        yes: set[int] = set()
    else:
        yes = {order[-1]} if rng.random() < 0.8 else set(order[-2:])
    frame = str(pick(rng, ASK_YOURSELF))
    said = [frame.format(x=m(i), yn=pick(rng, ASK_YES if i in yes else ASK_NO)) for i in order]
    if not yes:
        said.append(str(pick(rng, ASK_NONE_TAIL)))
    return " ".join(said), {"features": sorted(names[i] for i in yes)}, "asked-in-turn"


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
