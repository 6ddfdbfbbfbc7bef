"""A simulated person's free-text answers: varied, human-like wording for a structured answer.

The experiment runner asks a simulated person a question, takes the person's structured answer
(a feature subset, yes/no/unsure, a location, or "I don't know") and has this module *write* it
the way people talk: synonyms for feature names, the object's values instead of the feature
names ("because it's glass"), negations ("the colour has nothing to do with it"), complements
("all those, leaving the size aside"), hedges, chatty asides and typos. The project's parser
then reads the text back, so the cost of its mistakes shows up end to end.

This writer is deliberately separate from the parser's own training and calibration generators
(`dialogue/parsing/training/`: the corpus's `phrases.py` and `answers.py`, and `synth.py`) and
from the parser's lexicon: it imports nothing from `dialogue`, and
`tests/evals/test_answer_writer.py` checks that no written answer is an exact duplicate of a
templated training answer and that no frame here is a frame there. Otherwise the
free-text results would only measure how well the parser recalls its own templates.

>>> import numpy as np
>>> import inference as inf
>>> domain = inf.load_domain("dishwasher")
>>> q = inf.FeatureQuestion("yellow glass cup", domain.feature_names)
>>> written = write_answer(domain, q, frozenset({"material"}), np.random.default_rng(0))
>>> isinstance(written.text, str) and written.text != ""
True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from inference.domain import Domain, DomainObject
from inference.evidence import (
    AnswerValue,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)

__all__ = ["STYLES", "WrittenAnswer", "write_answer"]

# Everyday words for a feature, by feature name. A feature not listed is named by its own name.
FEATURE_SYNONYMS: dict[str, tuple[str, ...]] = {
    "color": ("hue", "colouring", "what colour it is", "its shade", "the paint on it"),
    "colour": ("hue", "colouring", "what colour it is", "its shade", "the dye"),
    "material": (
        "what it's built from",
        "the stuff it's made of",
        "its substance",
        "what it is made out of",
    ),
    "type": ("what sort of item it is", "the kind of object", "what the thing is", "its kind"),
    "category": ("what sort of food it is", "the food group", "its category", "what's inside"),
    "packaging": (
        "the container it's in",
        "how it's packed",
        "what it's wrapped in",
        "its packaging",
    ),
    "size": ("how large it is", "its size", "the dimensions", "how much room it takes"),
    "fabric": ("what it's woven from", "the cloth", "its fabric", "the textile"),
    "garment": (
        "what piece of clothing it is",
        "the sort of garment",
        "which item of clothing it is",
        "its garment type",
    ),
}

# How to say that an object has a value of a feature ("it's made of glass").
VALUE_FRAMES: dict[str, tuple[str, ...]] = {
    "color": ("it's {v}", "it's a {v} one", "the {v} colour of it"),
    "colour": ("it's {v}", "it's a {v} one", "the {v} colour of it"),
    "material": ("it's made of {v}", "it's a {v} thing", "{v} things go there"),
    "type": ("it's a {v}", "{v}s always go there", "it's one of the {v}s"),
    "category": ("it's {v}", "{v} belongs there", "that's a {v} item"),
    "packaging": ("it comes in a {v}", "it's in a {v}", "{v}s go there"),
    "size": ("it's a {v} one", "it's {v}", "{v} stuff goes there"),
    "fabric": ("it's {v}", "it's made of {v}", "{v} needs that"),
    "garment": ("it's a {v}", "{v} go there", "it's one of my {v}"),
}
GENERIC_VALUE_FRAMES = ("it's {v}", "it being {v} decided it", "the {v} thing")

FEATURE_FRAMES = (
    "what decided it was {x}",
    "I went by {x}",
    "it's all about {x} for me",
    "{x}, that's what I look at",
    "I sort those by {x}",
    "the deciding thing was {x}",
    "{x} is the reason",
    "oh it's {x}, obviously",
)
VALUE_REASON_FRAMES = (
    "it's because {x}",
    "well, {x}",
    "{x}, so it goes there",
    "simply because {x}",
    "mostly since {x}",
)
HEDGES = (
    "{x}, at a guess",
    "{x}, I'm fairly sure",
    "probably {x}, but don't quote me",
    "hmm, {x} maybe",
    "{x} if I had to pick",
)
NEGATION_FRAMES = (
    "{n} has nothing to do with it, {p} does",
    "not {n} at all; {p}",
    "{p}, {n} is irrelevant",
    "it wasn't about {n}, it was {p}",
    "ignore {n}, I care about {p}",
)
COMPLEMENT_FRAMES = (
    "all those, leaving {n} aside",
    "every one of those bar {n}",
    "the full list without {n}",
    "anything but {n} really",
)
ALL_FRAMES = (
    "each of those matters to me",
    "all three count, honestly",
    "a bit of every one of those",
    "every single one of them plays a part",
    "they all play into it",
)
NONE_FRAMES = (
    "it wasn't about any of those",
    "none of that really, it's just where I like it",
    "no feature in particular, that's just its spot",
    "honestly it's not any of those things",
    "not a single one of them, it's habit",
)
DONT_KNOW_FRAMES = (
    "no clue, sorry",
    "search me",
    "I can't really say",
    "hmm, I honestly couldn't tell you",
    "I'd have to think about that, I don't know",
    "good question, no idea at all",
)
YES_FRAMES = (
    "yes, that's right where it belongs",
    "yup, spot on",
    "that's correct, yes",
    "yeah, exactly so",
    "yes please, that's how I like it",
    "mm-hm, that's it",
    "yes yes, good",
    "bang on",
)
YES_HEDGED = ("I reckon so, yes", "yes I suppose", "probably yes", "yeah, I'd say so")
NO_FRAMES = (
    "nope, that's not it",
    "no, that's the wrong place",
    "not quite, no",
    "no, absolutely not",
    "nah, wrong spot",
    "no no, not like that",
    "wrong, sorry",
    "that isn't right, no",
)
NO_HEDGED = ("I don't think that's right", "probably not, no", "hmm, no I'd say not")
UNSURE_FRAMES = (
    "hmm, I'm honestly not sure",
    "could be, I can't remember",
    "no idea, sorry",
    "I really can't decide",
    "it varies, so I can't say",
    "not certain either way",
)
LOCATION_FRAMES = (
    "that one belongs in the {l}",
    "{l}, where it always goes",
    "I keep it in the {l}",
    "the {l} would be best",
    "it lives in the {l}",
    "pop it in the {l}",
)

# QWERTY neighbours for typo substitutions.
_NEIGHBOURS = {
    "a": "qsz",
    "b": "vn",
    "c": "xv",
    "d": "sf",
    "e": "wr",
    "f": "dg",
    "g": "fh",
    "h": "gj",
    "i": "uo",
    "j": "hk",
    "k": "jl",
    "l": "k",
    "m": "n",
    "n": "bm",
    "o": "ip",
    "p": "o",
    "q": "w",
    "r": "et",
    "s": "ad",
    "t": "ry",
    "u": "yi",
    "v": "cb",
    "w": "qe",
    "x": "zc",
    "y": "tu",
    "z": "x",
}

STYLES = (
    "names",
    "synonyms",
    "values",
    "negation",
    "complement",
    "hedge",
    "all",
    "none",
    "dont-know",
    "typo",
    "yes",
    "no",
    "unsure",
    "location-label",
    "location-parts",
    "location-negation",
    "location-id",
)


@dataclass(frozen=True, slots=True)
class WrittenAnswer:
    """The text a simulated person says, and which family of phrasings produced it."""

    text: str
    style: str


def write_answer(
    domain: Domain,
    question: Question,
    value: AnswerValue | None,
    rng: np.random.Generator,
    *,
    typo_rate: float = 0.12,
) -> WrittenAnswer:
    """Free text for the structured answer `value` to `question`.

    `value` is what the person means: a feature subset for a feature question, 'yes'/'no'/
    'unsure' for a yes/no question, a location id for a location question, or None for
    "I don't know". Randomness comes only from `rng`.
    """
    if not 0 <= typo_rate <= 1:
        raise ValueError(f"typo_rate must be a probability in [0, 1], got {typo_rate!r}")
    if isinstance(question, FeatureQuestion):
        written = _feature_answer(domain, question, value, rng)
    elif isinstance(question, HypothesisQuestion | StateQuestion):
        written = _confirm_answer(value, rng)
    elif isinstance(question, LocationQuestion):
        written = _location_answer(domain, value, rng)
    else:  # pragma: no cover - Question is a closed union
        raise TypeError(f"not a question: {question!r}")
    if written.style not in ("location-id",) and rng.random() < typo_rate:
        return WrittenAnswer(_typo(written.text, rng), "typo")
    return written


# ---------------------------------------------------------------- features


def _feature_answer(
    domain: Domain, question: FeatureQuestion, value: AnswerValue | None, rng: np.random.Generator
) -> WrittenAnswer:
    if value is None:
        return WrittenAnswer(_pick(rng, DONT_KNOW_FRAMES), "dont-know")
    if not isinstance(value, frozenset):
        raise ValueError(f"a feature answer must be a set of feature names, got {value!r}")
    offered = question.features
    chosen = [f for f in offered if f in value]
    rest = [f for f in offered if f not in value]
    if not chosen:
        return WrittenAnswer(_pick(rng, NONE_FRAMES), "none")
    obj = _object(domain, question.object)
    roll = rng.random()
    if not rest and len(offered) > 1 and roll < 0.5:
        frame = _pick(rng, ALL_FRAMES)
        if len(offered) != 3:
            frame = frame.replace("all three", "all of them")
        return WrittenAnswer(frame, "all")
    if rest and roll < 0.2:
        n = _name(rng, _pick(rng, rest))
        p = _conjoin([_name(rng, f) for f in chosen])
        return WrittenAnswer(_pick(rng, NEGATION_FRAMES).format(n=n, p=p), "negation")
    if rest and len(chosen) > 1 and roll < 0.35:
        n = _conjoin([_name(rng, f) for f in rest])
        return WrittenAnswer(_pick(rng, COMPLEMENT_FRAMES).format(n=n), "complement")
    if obj is not None and roll < 0.6:
        parts = [_value_phrase(rng, f, obj.value(f)) for f in chosen]
        return WrittenAnswer(_pick(rng, VALUE_REASON_FRAMES).format(x=_conjoin(parts)), "values")
    if roll < 0.75:
        x = _conjoin([_name(rng, f) for f in chosen])
        return WrittenAnswer(_pick(rng, HEDGES).format(x=x), "hedge")
    synonyms = rng.random() < 0.6
    x = _conjoin([_name(rng, f, synonyms_only=synonyms) for f in chosen])
    return WrittenAnswer(
        _pick(rng, FEATURE_FRAMES).format(x=x), "synonyms" if synonyms else "names"
    )


def _name(rng: np.random.Generator, feature: str, synonyms_only: bool = False) -> str:
    """A way of referring to a feature: 'the colour', 'its hue', 'what it's made of'."""
    synonyms = FEATURE_SYNONYMS.get(feature, ())
    if synonyms and (synonyms_only or rng.random() < 0.5):
        word = _pick(rng, synonyms)
        return word if word.startswith(("what", "how", "which", "its", "the")) else f"the {word}"
    plain = "colour" if feature == "color" and rng.random() < 0.5 else feature
    return f"{_pick(rng, ('the', 'its'))} {plain}"


def _value_phrase(rng: np.random.Generator, feature: str, value: str) -> str:
    return _pick(rng, VALUE_FRAMES.get(feature, GENERIC_VALUE_FRAMES)).format(v=value)


# ---------------------------------------------------------------- yes / no


def _confirm_answer(value: AnswerValue | None, rng: np.random.Generator) -> WrittenAnswer:
    pool: Sequence[str]
    if value is None or value == "unsure":
        pool = UNSURE_FRAMES if rng.random() < 0.7 else DONT_KNOW_FRAMES
        return WrittenAnswer(_pick(rng, pool), "unsure")
    if value == "yes":
        pool = YES_FRAMES if rng.random() < 0.8 else YES_HEDGED
        return WrittenAnswer(_pick(rng, pool), "yes")
    if value == "no":
        pool = NO_FRAMES if rng.random() < 0.8 else NO_HEDGED
        return WrittenAnswer(_pick(rng, pool), "no")
    raise ValueError(f"a yes/no answer must be 'yes', 'no' or 'unsure', got {value!r}")


# ---------------------------------------------------------------- locations


def _location_answer(
    domain: Domain, value: AnswerValue | None, rng: np.random.Generator
) -> WrittenAnswer:
    if value is None:
        return WrittenAnswer(_pick(rng, DONT_KNOW_FRAMES), "dont-know")
    if not isinstance(value, str) or value not in domain.location_ids:
        raise ValueError(
            f"a location answer must be one of {list(domain.location_ids)}, got {value!r}"
        )
    label = domain.location(value).label
    parts = [p.strip() for p in label.split(",") if p.strip()]
    roll = rng.random()
    if len(parts) > 1 and roll < 0.3:
        # "top rack, left" -> "the left of the top rack"
        text = _pick(rng, ("the {b} of the {a}", "{a}, on the {b}", "on the {a}, {b} side"))
        return WrittenAnswer(text.format(a=parts[0], b=parts[-1]), "location-parts")
    if roll < 0.45:
        others = [loc.label for loc in domain.locations if loc.id != value]
        text = f"not in the {_pick(rng, others)} - the {label}"
        return WrittenAnswer(text, "location-negation")
    if roll < 0.52:
        return WrittenAnswer(f"slot {value}", "location-id")
    return WrittenAnswer(_pick(rng, LOCATION_FRAMES).format(l=label), "location-label")


# ---------------------------------------------------------------- helpers


def _object(domain: Domain, name: str) -> DomainObject | None:
    for obj in domain.objects:
        if obj.name == name:
            return obj
    return None


def _pick(rng: np.random.Generator, items: Sequence[str]) -> str:
    return str(items[int(rng.integers(len(items)))])


def _conjoin(parts: Sequence[str]) -> str:
    if len(parts) == 1:
        return parts[0]
    return (
        " plus ".join(parts)
        if len(parts) == 2
        else ", ".join(parts[:-1]) + " and also " + (parts[-1])
    )


def _typo(text: str, rng: np.random.Generator) -> str:
    """One slip of the finger in a longer word: a neighbouring key, or a doubled letter."""
    words = text.split(" ")
    long = [i for i, w in enumerate(words) if len(w) >= 4 and w.isalpha()]
    if not long:
        return text
    i = long[int(rng.integers(len(long)))]
    word = words[i]
    j = int(rng.integers(1, len(word)))
    char = word[j].lower()
    if char in _NEIGHBOURS and rng.random() < 0.6:
        word = word[:j] + _pick(rng, _NEIGHBOURS[char]) + word[j + 1 :]
    else:
        word = word[:j] + word[j] + word[j:]
    words[i] = word
    return " ".join(words)
