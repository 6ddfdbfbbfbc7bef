"""Turn a structured question into a short English question, with the model or a template.

The 135M model alone phrases poorly, so it is given a few-shot prompt (examples from a toolbox and
a bookshelf, never the domain being asked about, so it has nothing to copy), samples a few
candidates in one batch, and each candidate must pass `validate`: it is one short question, it
names the object, and it offers exactly what the structured question offers. The valid candidate
with the best log-likelihood per token wins; when none is valid the deterministic
`template_text` is used. Either way the result records the path taken and why.

Nothing downstream sees raw model text: a candidate only becomes `PhrasedQuestion.text` after it
passes every rule.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

from dialogue._errors import DialogueError
from dialogue.model.prompts import render
from dialogue.model.seam import Generation, LanguageModel, StopReason, chatml
from inference.domain import Domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)

__all__ = [
    "MAX_WORDS",
    "Candidate",
    "Failure",
    "PhrasedQuestion",
    "PhrasingError",
    "PhrasingPath",
    "Rule",
    "choose",
    "phrase_prompt",
    "phrase_question",
    "reask_text",
    "template_text",
    "validate",
]

PhrasingPath = Literal["model", "template"]
Rule = Literal[
    "empty",
    "newline",
    "markup",
    "not_question",
    "several_questions",
    "too_long",
    "repeated",
    "unfinished",
    "object_missing",
    "feature_missing",
    "feature_extra",
    "value_missing",
    "value_extra",
    "target_missing",
    "location_extra",
    "negated",
    "agreement",
    "verb_missing",
]

MAX_WORDS = 25
MAX_NEW_TOKENS = 30
# Stopping at the question mark ends a candidate where the question ends, before the small model
# can ramble on; the mark is put back (see `_clean`).
STOP = ("?",)


class PhrasingError(DialogueError):
    """A question does not fit the domain it is to be phrased for, or a prompt is malformed."""


@dataclass(frozen=True, slots=True)
class Failure:
    """One validation rule a candidate breaks, and what exactly is wrong."""

    rule: Rule
    detail: str

    def __str__(self) -> str:
        return f"{self.rule}: {self.detail}" if self.detail else self.rule


@dataclass(frozen=True, slots=True)
class Candidate:
    """One sampled phrasing: its cleaned text, the model's score and the rules it breaks."""

    text: str
    log_prob: float
    n_tokens: int
    stopped: StopReason
    failures: tuple[Failure, ...]

    @property
    def valid(self) -> bool:
        return not self.failures

    @property
    def score(self) -> float:
        """Mean log-probability per generated token (longer texts are not penalised)."""
        return self.log_prob / max(self.n_tokens, 1)


@dataclass(frozen=True, slots=True)
class PhrasedQuestion:
    """The wording to show for `question`, which path produced it and why."""

    question: Question
    text: str
    path: PhrasingPath
    reason: str
    template: str
    candidates: tuple[Candidate, ...] = ()
    elapsed_s: float = field(default=0.0, compare=False)


# ---------------------------------------------------------------- the deterministic template


def template_text(question: Question, domain: Domain) -> str:
    """A deterministic wording of `question`, using location and group labels, never ids."""
    if isinstance(question, FeatureQuestion):
        if not question.features:
            raise PhrasingError(f"feature question about {question.object!r} offers no features")
        _check_features(question.features, domain)
        names = [FEATURE_DISPLAY.get(f, f) for f in question.features]
        they = _plural_name(question.object)
        if len(names) == 1:
            return (
                f"Did the {names[0]} of the {question.object} matter for where "
                f"{'they go' if they else 'it goes'}?"
            )
        return (
            f"Which mattered for where the {question.object} {'go' if they else 'goes'}: "
            f"{'their' if they else 'its'} {_join(names, 'or')}?"
        )
    if isinstance(question, HypothesisQuestion):
        _check_locations(question.locations, domain)
        where = _place_phrase(question.target)
        if not question.condition:
            return f"Does everything go {where}?"
        return f"Do {_items_phrase(question.condition, domain)} go {where}?"
    if isinstance(question, StateQuestion):
        label = _location_label(question.location, domain)
        verb = "Are" if _plural_name(question.object) else "Is"
        return f"{verb} the {question.object} placed correctly {_place_phrase(label)}?"
    return f"Where should the {question.object} go?"


def reask_text(question: Question, domain: Domain) -> str:
    """The question again, for when an answer could not be read, with how to answer it."""
    sorry = "Sorry, I didn't catch that."
    text = template_text(question, domain)
    if isinstance(question, FeatureQuestion):
        if len(question.features) == 1:  # a yes/no question
            return f"{sorry} {text} Please say yes, no or not sure."
        return f"{sorry} {text} You can name more than one."
    if isinstance(question, HypothesisQuestion | StateQuestion):
        return f"{sorry} {text} Please say yes, no or not sure."
    labels = [loc.label for loc in domain.locations]
    sep = "; " if any("," in label for label in labels) else ", "
    options = sep.join(labels[:-1]) + f"{sep.rstrip()} or {labels[-1]}"
    return f"{sorry} {text} The places are: {options}."


def _join(words: Sequence[str], conjunction: str) -> str:
    if len(words) == 1:
        return words[0]
    return f"{', '.join(words[:-1])} {conjunction} {words[-1]}"


# Labels whose last word is a container take "in"; shelves, racks and sides take "on".
_IN_WORDS = frozenset(
    "basket bag box bin drawer cupboard fridge wash sink wardrobe hamper machine cabinet case "
    "tray".split()
)
# Features whose values are nouns: "white shirts", not "white shirt items".
_NOUN_FEATURES = frozenset({"type", "garment", "packaging", "kind", "item", "object"})
_SIZE_FEATURES = frozenset({"size"})
# How a feature is named in a question when its bare name reads badly ("its garment").
FEATURE_DISPLAY: dict[str, str] = {"garment": "kind of garment"}


def _plural_name(name: str) -> bool:
    """Whether an object's name is plural ('black denim trousers', not 'small can of beans')."""
    words = name.lower().split()
    return "of" not in words and words[-1].endswith("s") and not words[-1].endswith("ss")


def _place_phrase(label: str) -> str:
    last = label.replace(",", " ").split()[-1].lower()
    inside = last in _IN_WORDS or _singular(last) in _IN_WORDS
    return f"{'in' if inside else 'on'} the {label}"


def _singular(word: str) -> str:
    for ending, replacement in (("ies", "y"), ("xes", "x"), ("ses", "s"), ("s", "")):
        if word.endswith(ending):
            return word[: -len(ending)] + replacement
    return word


def _items_phrase(condition: Sequence[tuple[str, str]], domain: Domain) -> str:
    order = {name: i for i, name in enumerate(domain.feature_names)}
    for feature, _ in condition:
        if feature not in order:
            raise PhrasingError(
                f"unknown feature {feature!r}; features are {list(domain.feature_names)}"
            )
    # Size comes first in English ("small spice jars"), then the domain's order.
    ordered = sorted(condition, key=lambda pair: (pair[0] not in _SIZE_FEATURES, order[pair[0]]))
    nouns = [value for feature, value in ordered if feature in _NOUN_FEATURES]
    adjectives = [value for feature, value in ordered if feature not in _NOUN_FEATURES]
    head = " ".join(_plural(noun) for noun in nouns[-1:]) if nouns else "items"
    return " ".join([*adjectives, *nouns[:-1], head])


def _plural(noun: str) -> str:
    if noun.endswith(("ss", "sh", "ch", "x", "z")):
        return noun + "es"
    if noun.endswith("s"):
        return noun  # already plural: trousers, socks
    if len(noun) > 1 and noun.endswith("y") and noun[-2] not in "aeiou":
        return noun[:-1] + "ies"
    return noun + "s"


def _location_label(location_id: str, domain: Domain) -> str:
    try:
        return domain.location(location_id).label
    except KeyError:
        raise PhrasingError(
            f"unknown location {location_id!r}; locations are {list(domain.location_ids)}"
        ) from None


def _check_locations(location_ids: Sequence[str], domain: Domain) -> None:
    for location_id in location_ids:
        _location_label(location_id, domain)


def _check_features(features: Sequence[str], domain: Domain) -> None:
    for feature in features:
        if feature not in domain.feature_names:
            raise PhrasingError(
                f"unknown feature {feature!r}; features are {list(domain.feature_names)}"
            )


# ---------------------------------------------------------------- the prompt


_ROLE_LINE = re.compile(r"^<<(system|user|assistant)>>$", re.MULTILINE)


def phrase_prompt(question: Question, domain: Domain) -> tuple[str, str]:
    """The (prefix, prompt) pair for `question`: the few-shot part, then this question's turn.

    The prefix depends only on the question's kind, so the model keeps one cached prefix per kind.
    """
    messages = _messages(render(f"phrase_{question.kind}.j2", **_prompt_vars(question, domain)))
    if len(messages) < 2 or messages[-1][0] != "user":
        raise PhrasingError(f"prompt phrase_{question.kind}.j2 must end with a user turn")
    prefix = chatml(messages[:-1], add_generation_prompt=False)
    full = chatml(messages, add_generation_prompt=True)
    return prefix, full[len(prefix) :]


def _messages(rendered: str) -> list[tuple[str, str]]:
    """Split a rendered prompt at its `<<role>>` lines into (role, content) messages."""
    parts = _ROLE_LINE.split(rendered)
    if parts[0].strip():
        raise PhrasingError("a phrasing prompt must start with a <<role>> line")
    return [(role, content.strip()) for role, content in zip(parts[1::2], parts[2::2], strict=True)]


def _prompt_vars(question: Question, domain: Domain) -> dict[str, object]:
    variables: dict[str, object] = {
        "object": question.object,
        "draft": template_text(question, domain),
    }
    if isinstance(question, FeatureQuestion):
        variables["choices"] = ", ".join(question.features)
    elif isinstance(question, HypothesisQuestion):
        variables["items"] = (
            _items_phrase(question.condition, domain) if question.condition else "everything"
        )
        variables["place"] = question.target
    elif isinstance(question, StateQuestion):
        variables["place"] = _location_label(question.location, domain)
    return variables


# ---------------------------------------------------------------- phrasing with the model


def phrase_question(
    question: Question,
    domain: Domain,
    model: LanguageModel,
    *,
    rng_seed: int = 0,
    num_candidates: int = 4,
    time_budget_s: float = 0.9,
    temperature: float = 0.7,
    max_new_tokens: int = MAX_NEW_TOKENS,
) -> PhrasedQuestion:
    """Phrase `question` with `model` when a sampled candidate validates, else by template.

    Samples `num_candidates` continuations in one batch within `time_budget_s` (0 candidates
    means the template). A model failure (any `DialogueError` from `generate`) falls back to the
    template rather than ending the dialogue; a question that does not fit `domain` raises
    `PhrasingError`.
    """
    started = time.perf_counter()
    if num_candidates < 0:
        raise PhrasingError(f"num_candidates must be at least 0, got {num_candidates}")
    if not time_budget_s > 0:
        raise PhrasingError(f"time_budget_s must be positive, got {time_budget_s}")
    template = template_text(question, domain)
    if num_candidates == 0:
        return PhrasedQuestion(
            question,
            template,
            "template",
            "no candidates were asked for",
            template,
            (),
            time.perf_counter() - started,
        )
    prefix, prompt = phrase_prompt(question, domain)
    try:
        generations = model.generate(
            prefix,
            prompt,
            max_new_tokens=max_new_tokens,
            time_budget_s=time_budget_s,
            num_samples=num_candidates,
            temperature=temperature,
            seed=rng_seed,
            stop=STOP,
        )
    except DialogueError as exc:
        return PhrasedQuestion(
            question,
            template,
            "template",
            f"model error: {exc}",
            template,
            (),
            time.perf_counter() - started,
        )
    candidates = tuple(_candidate(g, question, domain) for g in generations)
    return choose(question, template, candidates, time.perf_counter() - started)


def choose(
    question: Question, template: str, candidates: tuple[Candidate, ...], elapsed_s: float = 0.0
) -> PhrasedQuestion:
    """The best valid candidate by log-likelihood per token (the first on ties), else template."""
    valid = [c for c in candidates if c.valid]
    if valid:
        best = max(valid, key=lambda c: c.score)  # max keeps the first of equal scores
        reason = (
            f"best of {len(valid)} valid candidate{'s' if len(valid) != 1 else ''} "
            f"(of {len(candidates)}) by log-probability per token"
        )
        return PhrasedQuestion(
            question, best.text, "model", reason, template, candidates, elapsed_s
        )
    counts = Counter(f.rule for c in candidates for f in c.failures)
    summary = ", ".join(f"{rule} x{n}" for rule, n in sorted(counts.items()))
    reason = f"no valid candidate of {len(candidates)}: {summary or 'none generated'}"
    return PhrasedQuestion(question, template, "template", reason, template, candidates, elapsed_s)


def _candidate(generation: Generation, question: Question, domain: Domain) -> Candidate:
    text = _clean(generation)
    if generation.stopped in ("max_tokens", "time") and not text.endswith("?"):
        # Cut off mid-sentence: its other failures would only restate that.
        failures: tuple[Failure, ...] = (
            Failure("unfinished", f"generation ended by {generation.stopped}"),
        )
    else:
        failures = validate(text, question, domain)
    return Candidate(text, generation.log_prob, generation.n_tokens, generation.stopped, failures)


_QUOTES = "\"'`\u201c\u201d\u2018\u2019"


def _clean(generation: Generation) -> str:
    """The candidate's text: surrounding space and quotes dropped, the stop '?' put back."""
    text = generation.text.strip().strip(_QUOTES).strip()
    if generation.stopped == "stop":
        text += "?"
    if text[:1].islower():
        text = text[0].upper() + text[1:]
    return text


# ---------------------------------------------------------------- validation

_MARKUP = re.compile(
    r"<\||\|>|\{\{|\}\}|\{%|%\}|<<|>>|im_start|im_end|endoftext|"
    r"^\s*(assistant|user|system|draft|object|choices|question|items|place|reword)\s*:",
    re.IGNORECASE,
)
# A question about where things go says so with one of these ("Where can I get a shirt?" and
# "Does the sweater please the basket?" do not).
_PLACEMENT_VERB = re.compile(
    r"\b(belongs?|go|goes|going|placed?|put|puts|kept|keep|stays?|stored?|sits?|be|"
    r"lives?|fits?|move|moved|washed?|sorted?|found|like|want|prefer)\b"
)
_NEGATION = re.compile(r"\b(not|never|no|none|nothing|neither|nor)\b|n't\b", re.IGNORECASE)
# Words a label may share with others without naming a place by themselves.
_LABEL_STOPWORDS = frozenset({"the", "of", "and", "a", "an", "in", "on", "at"})

# The words a question may use for a feature, by the feature's name. A domain not listed here
# still works through its own feature names.
FEATURE_SYNONYMS: dict[str, tuple[str, ...]] = {
    "color": ("color", "colour"),
    "colour": ("colour", "color"),
    "material": ("material", "made of", "made from"),
    "fabric": ("fabric", "material", "cloth", "made of", "made from"),
    "type": ("type", "kind"),
    "category": ("category", "kind", "type"),
    "garment": ("garment", "clothing", "kind of clothing", "type of clothing", "kind", "type"),
    "packaging": ("packaging", "package", "container"),
    "size": ("size", "how big"),
    "shape": ("shape",),
}


def validate(text: str, question: Question, domain: Domain) -> tuple[Failure, ...]:
    """Every rule `text` breaks as a phrasing of `question`; empty when it is acceptable.

    Generic rules: one question (ends with '?', no other '?'), at most MAX_WORDS words, one line,
    no template or ChatML leftovers, no run of three words said twice.

    By kind: a feature question names the object, every offered feature (by a synonym) and no
    other feature; a hypothesis question names every condition value and the target, and no
    other value or place; a state question names the object and its place and no other; a
    location question names the object and either no place or all of them. Yes/no questions
    must not be negated, since that would flip what "yes" means, and a hypothesis question's
    opening verb must agree with its subject ("Do glass items", not "Does"; "Are the socks").
    Questions about places must use a placement verb (belong, go, put, kept...).
    """
    stripped = text.strip()
    if not stripped:
        return (Failure("empty", ""),)
    failures: list[Failure] = []
    if "\n" in stripped or "\r" in stripped:
        failures.append(Failure("newline", ""))
    markup = _MARKUP.search(stripped)
    if markup:
        failures.append(Failure("markup", repr(markup.group(0).strip())))
    if not stripped.endswith("?"):
        failures.append(Failure("not_question", "does not end with '?'"))
    if stripped.count("?") > 1:
        failures.append(Failure("several_questions", f"{stripped.count('?')} question marks"))
    words = len(stripped.split())
    if words > MAX_WORDS:
        failures.append(Failure("too_long", f"{words} words > {MAX_WORDS}"))
    repeated = _repeated_phrase(stripped.lower())
    if repeated:
        failures.append(Failure("repeated", repr(repeated)))
    failures.extend(_content_failures(stripped.lower(), question, domain))
    return tuple(failures)


def _repeated_phrase(text: str, n: int = 3) -> str | None:
    """The first run of `n` words said twice ("on the top shelf, the top shelf"), if any."""
    words = re.findall(r"[a-z']+", text)
    seen: set[tuple[str, ...]] = set()
    for i in range(len(words) - n + 1):
        gram = tuple(words[i : i + n])
        if gram in seen:
            return " ".join(gram)
        seen.add(gram)
    return None


def _content_failures(text: str, question: Question, domain: Domain) -> Iterable[Failure]:
    # Object and cover names are masked first: "the yellow glass cup" is the object, not an
    # offer of the values yellow, glass and cup.
    names = [question.object]
    if isinstance(question, HypothesisQuestion):
        names += list(question.covers)
    if not isinstance(question, HypothesisQuestion) and not _names_object(text, question.object):
        yield Failure("object_missing", question.object)
    masked = _mask(text, sorted(names, key=len, reverse=True))
    if not isinstance(question, FeatureQuestion) and not _PLACEMENT_VERB.search(masked):
        yield Failure("verb_missing", "says nothing about putting it somewhere")
    if isinstance(question, FeatureQuestion):
        yield from _feature_failures(masked, question, domain)
        yield from _place_failures(masked, (), domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
    elif isinstance(question, HypothesisQuestion):
        values = tuple(value for _, value in question.condition)
        for value in values:
            if not _mentions(masked, value):
                yield Failure("value_missing", value)
        yield from _value_failures(masked, values, domain)
        yield from _place_failures(masked, question.locations, domain, question.target)
        yield from _negation_failures(masked)
        yield from _agreement_failures(text, plural=bool(question.condition))
    elif isinstance(question, StateQuestion):
        yield from _place_failures(masked, (question.location,), domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
        yield from _negation_failures(masked)
        yield from _agreement_failures(text, plural=_plural_name(question.object))
    elif isinstance(question, LocationQuestion):
        yield from _place_failures(masked, None, domain)
        yield from _value_failures(masked, _own_values(question.object, domain), domain)
        yield from _agreement_failures(text, plural=_plural_name(question.object))


def _pattern(phrase: str) -> re.Pattern[str]:
    """A phrase as whole words, any spacing, with an optional plural ending."""
    words = [re.escape(w) for w in phrase.lower().replace(",", " ").split()]
    return re.compile(r"(?<![a-z])" + r"\s+".join(words) + r"(?:s|es)?(?![a-z])")


def _mentions(text: str, phrase: str) -> bool:
    return bool(phrase.strip()) and _pattern(phrase).search(text) is not None


def _mask(text: str, phrases: Iterable[str]) -> str:
    for phrase in phrases:
        if phrase.strip():
            text = _pattern(phrase).sub(" _ ", text)
    return text


def _head_words(name: str) -> set[str]:
    """The words that name an object on their own: 'cup' of 'yellow glass cup', and both 'can'
    and 'beans' of 'small can of beans'."""
    words = name.lower().split()
    heads = {words[-1]}
    if "of" in words[1:-1]:
        heads.add(words[words.index("of") - 1])
    return heads


def _names_object(text: str, name: str) -> bool:
    return _mentions(text, name) or any(_mentions(text, w) for w in _head_words(name))


def _own_values(name: str, domain: Domain) -> tuple[str, ...]:
    """The object's own feature values (when it is a domain object) and its name's words."""
    values = list(name.lower().split())
    try:
        values += [value for _, value in domain.object(name).features]
    except KeyError:
        pass
    return tuple(values)


def _feature_words(domain: Domain) -> dict[str, tuple[str, ...]]:
    """Each feature's words in this domain; a word that is another feature's name, or that two
    features share, names neither."""
    names = domain.feature_names
    raw = {f: tuple(dict.fromkeys((f, *FEATURE_SYNONYMS.get(f, ())))) for f in names}
    counts = Counter(w for words in raw.values() for w in words)
    return {
        f: tuple(w for w in words if w == f or (w not in names and counts[w] == 1))
        for f, words in raw.items()
    }


def _feature_failures(text: str, question: FeatureQuestion, domain: Domain) -> Iterable[Failure]:
    text = _mask_places(text, domain)
    words = _feature_words(domain)
    every = sorted({w for ws in words.values() for w in ws}, key=len, reverse=True)
    # "what kind of fabric" names the fabric, not a kind.
    alternatives = "|".join(re.escape(w) for w in every)
    text = re.sub(rf"\b(?:kind|type|sort) of (?:the |its |their )?({alternatives})\b", r"\1", text)
    for feature in domain.feature_names:
        said = any(_mentions(text, w) for w in words[feature])
        if feature in question.features and not said:
            yield Failure("feature_missing", feature)
        elif feature not in question.features and said:
            yield Failure("feature_extra", feature)


def _mask_places(text: str, domain: Domain) -> str:
    labels = [label for label, _ in _labelled_sets(domain)]
    return _mask(text, sorted(labels, key=len, reverse=True))


def _value_failures(text: str, allowed: Sequence[str], domain: Domain) -> Iterable[Failure]:
    text = _mask_places(text, domain)
    allowed_lower = {a.lower() for a in allowed}
    for feature in domain.features:
        for value in feature.values:
            if value.lower() not in allowed_lower and _mentions(text, value):
                yield Failure("value_extra", f"{feature.name}={value}")


def _labelled_sets(domain: Domain) -> list[tuple[str, frozenset[str]]]:
    sets = [(loc.label, frozenset({loc.id})) for loc in domain.locations]
    return sets + [(group, frozenset(members)) for group, members in domain.location_groups]


def _label_words(label: str) -> set[str]:
    return {w for w in label.lower().replace(",", " ").split() if w not in _LABEL_STOPWORDS}


def _place_failures(
    text: str, locations: Sequence[str] | None, domain: Domain, target: str | None = None
) -> Iterable[Failure]:
    """Places named in `text` against the places the question offers.

    `locations` () offers no place, None offers none or all of them, and otherwise the text must
    name the target (the label of those locations) and no word of any other place's label, except
    words of labels that contain the target (the 'top rack' of 'top rack, left').
    """
    labelled = _labelled_sets(domain)
    vocabulary = set().union(*(_label_words(label) for label, _ in labelled))
    said = {w for w in vocabulary if _mentions(text, w)}
    if locations is None:
        unnamed = [
            loc.label
            for loc in domain.locations
            if not all(_mentions(text, w) for w in _label_words(loc.label))
        ]
        if said and unnamed:
            yield Failure(
                "location_extra",
                f"names some places ({', '.join(sorted(said))}) but not {', '.join(unnamed)}",
            )
        return
    if not locations:
        for word in sorted(said):
            yield Failure("location_extra", word)
        return
    wanted = frozenset(locations)
    if target is None:
        target = next((label for label, ids in labelled if ids == wanted), None)
        if target is None:
            raise PhrasingError(f"no location or group label for {sorted(wanted)}")
    allowed = _label_words(target).union(
        *(_label_words(label) for label, ids in labelled if ids >= wanted)
    )
    missing = [w for w in sorted(_label_words(target)) if not _mentions(text, w)]
    if missing:
        yield Failure("target_missing", f"{target} (no {', '.join(missing)})")
    for word in sorted(said - allowed):
        yield Failure("location_extra", word)


_SINGULAR_VERBS = frozenset({"does", "is", "was", "has"})
_PLURAL_VERBS = frozenset({"do", "are", "were", "have"})


_WH_WORDS = frozenset({"where", "which", "what", "how", "why", "when"})


def _agreement_failures(text: str, *, plural: bool) -> Iterable[Failure]:
    """The opening verb agrees with the subject: "Do glass items", "Where do the socks go"."""
    words = text.split()
    if words and words[0] in _WH_WORDS:
        words = words[1:]
    verb = words[0] if words else ""
    if verb in (_SINGULAR_VERBS if plural else _PLURAL_VERBS):
        yield Failure("agreement", f"{verb!r} with a {'plural' if plural else 'singular'} subject")


def _negation_failures(text: str) -> Iterable[Failure]:
    negation = _NEGATION.search(text)
    if negation:
        yield Failure("negated", repr(negation.group(0)))
