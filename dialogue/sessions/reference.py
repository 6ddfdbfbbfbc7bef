"""What a message refers to: the object it names, a place named relative to another, a value heard.

Pure functions over normalised tokens (`dialogue.parsing.normalise`), the domain and the
placements; the dialogue-act reading (`acts`) takes its slots from them. The words they look
for are data: `acts.toml` here, and the parser's lexicon for values and their synonyms.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources

from dialogue._errors import DialogueError
from dialogue.lexicon import lexicon
from dialogue.parsing import normalise
from inference.domain import Domain, DomainObject

Tokens = tuple[str, ...]
Move = tuple[int, int] | str  # (rows down, columns right), or "other side" / "other row"

_LEX = lexicon()
_ARTICLES = frozenset({"the", "a", "an", "my", "that", "this", "your"})
# Where a referring phrase ends ("next to the mug, please", "where the cup is").
_PHRASE_ENDS = frozenset({",", "and", "but", "please", "is", "are", "goes", "go", "then", "too"})


class VocabularyError(DialogueError):
    """`acts.toml` is malformed; the message names the key."""


@dataclass(frozen=True, slots=True)
class Vocabulary:
    relative: tuple[tuple[Tokens, Move], ...]  # longest phrases first
    reference_cues: tuple[Tokens, ...]
    question_openers: frozenset[str]
    why: tuple[Tokens, ...]
    unsure: tuple[Tokens, ...]
    yes_idioms: tuple[Tokens, ...]  # longest first


_MOVES: dict[str, Move] = {
    "down": (1, 0),
    "up": (-1, 0),
    "left": (0, -1),
    "right": (0, 1),
    "other_side": "other side",
    "other_row": "other row",
}


@cache
def vocabulary() -> Vocabulary:
    text = (resources.files("dialogue.sessions") / "acts.toml").read_text(encoding="utf-8")
    raw = tomllib.loads(text)

    def phrases(section: str, key: str) -> tuple[Tokens, ...]:
        items = raw.get(section, {}).get(key)
        if not isinstance(items, list) or not all(isinstance(i, str) and i for i in items):
            raise VocabularyError(f"acts.toml: [{section}] {key} must be a list of phrases")
        return tuple(tuple(normalise(i)) for i in items)

    relative = [(p, move) for key, move in _MOVES.items() for p in phrases("relative", key)]
    relative.sort(key=lambda item: -len(item[0]))
    unsure = {*phrases("unsure", "more"), *(tuple(normalise(p)) for p in _LEX.dont_know_more)}
    return Vocabulary(
        tuple(relative),
        phrases("reference", "cues"),
        frozenset(w for p in phrases("question", "openers") for w in p),
        phrases("question", "why"),
        tuple(sorted(unsure, key=len, reverse=True)),
        tuple(sorted(phrases("acceptance", "idioms"), key=len, reverse=True)),
    )


def find(tokens: Sequence[str], phrase: Tokens, start: int = 0) -> int:
    """The index where `phrase` first occurs in `tokens` from `start`, or -1."""
    n = len(phrase)
    for i in range(start, len(tokens) - n + 1):
        if tuple(tokens[i : i + n]) == phrase:
            return i
    return -1


def says_any(tokens: Sequence[str], phrases: Sequence[Tokens]) -> bool:
    return any(find(tokens, p) >= 0 for p in phrases)


def without_labels(tokens: Sequence[str], domain: Domain) -> Tokens:
    """The tokens with every location label's words dropped where the whole label occurs, and
    its distinctive words anywhere ("whites" of "whites basket" is a place, not a colour)."""
    out = list(tokens)
    label_words: set[str] = set()
    for loc in domain.locations:
        words = tuple(w for w in normalise(loc.label) if w != ",")
        label_words.update(w for w in words if w not in _LEX.common_words)
        i = find(out, words)
        while words and i >= 0:
            out[i : i + len(words)] = ["|"] * len(words)
            i = find(out, words, i + len(words))
    return tuple("|" if w in label_words else w for w in out)


def without_label_words(tokens: Sequence[str], domain: Domain) -> Tokens:
    """The tokens without any word of a location label ("right" of "top rack, right" is a
    side there, not a yes)."""
    words = {w for loc in domain.locations for w in normalise(loc.label) if w != ","}
    return tuple("," if w in words else w for w in tokens)


def without_phrases(tokens: Sequence[str], phrases: Sequence[Tokens]) -> Tokens:
    """The tokens with every occurrence of `phrases` (longest first) cut out."""
    out = list(tokens)
    for phrase in phrases:
        i = find(out, phrase)
        while i >= 0:
            out[i : i + len(phrase)] = [","]
            i = find(out, phrase, i + 1)
    return tuple(out)


# ---------------------------------------------------------------- objects


def _forms(word: str) -> frozenset[str]:
    forms = {word, word + "s", word + "es"}
    if word.endswith("y"):
        forms.add(word[:-1] + "ies")
    return frozenset(forms)


@cache
def _units(obj: DomainObject) -> frozenset[Tokens]:
    """The phrases that name `obj`: the words of its name, its values and their synonyms."""
    units: set[Tokens] = set()
    for word in normalise(obj.name):
        if word not in _LEX.stopwords and word not in _LEX.ambiguous_value_words:
            units.add((word,))
    for _, value in obj.features:
        units.update(_value_units(value))
    # "mugs" (a synonym of "mug") is one of "mug"'s forms already: counted once.
    singles = {u[0] for u in units if len(u) == 1}
    return frozenset(
        u
        for u in units
        if not (len(u) == 1 and any(u[0] != w and u[0] in _forms(w) for w in singles))
    )


def _position(tokens: Sequence[str], unit: Tokens) -> int:
    """Where `unit` occurs in `tokens` (its last word in any plural form), or -1."""
    *head, last = unit
    n = len(unit)
    for i in range(len(tokens) - n + 1):
        if tuple(tokens[i : i + n - 1]) == tuple(head) and tokens[i + n - 1] in _forms(last):
            return i
    return -1


def _says(tokens: Sequence[str], unit: Tokens) -> bool:
    return _position(tokens, unit) >= 0


@cache
def _value_units(value: str) -> tuple[Tokens, ...]:
    """The phrases that name a feature value: the value and its synonyms."""
    skip = _LEX.ambiguous_value_words | _LEX.stopwords
    units = (tuple(normalise(p)) for p in (value, *_LEX.value_synonyms.get(value, ())))
    return tuple(u for u in units if u and not (len(u) == 1 and u[0] in skip))


def mention_score(tokens: Sequence[str], domain: Domain, obj: DomainObject) -> int:
    """How many words of `obj`'s naming phrases the text says ("coffee cup" names the mug
    more than the cups); 0 when it names another value of one of `obj`'s features ("the red
    cup" is not the yellow cup)."""
    said = sum(len(unit) for unit in _units(obj) if _says(tokens, unit))
    if not said:
        return 0
    for feature in domain.features:
        own = obj.value(feature.name)
        if any(_says(tokens, u) for u in _value_units(own)):
            continue
        for other in feature.values:
            if other != own and any(_says(tokens, u) for u in _value_units(other)):
                return 0
    return said


@dataclass(frozen=True, slots=True)
class Mention:
    """The objects a text names best (ties kept), and those of them that are placed."""

    named: tuple[str, ...]
    placed: tuple[str, ...]


def mentioned_objects(
    tokens: Sequence[str], domain: Domain, placements: Mapping[str, str]
) -> Mention:
    scores = [(mention_score(tokens, domain, o), o.name) for o in domain.objects]
    best = max((s for s, _ in scores), default=0)
    if best == 0:
        return Mention((), ())
    named = tuple(name for s, name in scores if s == best)
    return Mention(named, tuple(n for n in named if n in placements))


def names_head(tokens: Sequence[str], name: str) -> bool:
    """Whether the text says the last word of an object's name ("the bowl", "the red bowl")."""
    words = [w for w in normalise(name) if w not in _LEX.stopwords]
    return bool(words) and _says(tokens, (words[-1],))


def reference_place(
    tokens: Sequence[str], domain: Domain, placements: Mapping[str, str], skip: str | None
) -> tuple[str, str, Tokens] | None:
    """("next to the mug"): (the placed object referred to, its location, the tokens without
    the phrase), when the text refers to exactly one placed object other than `skip`."""
    for cue in vocabulary().reference_cues:
        at = find(tokens, cue)
        if at < 0:
            continue
        end = at + len(cue)
        while end < len(tokens) and tokens[end] in _ARTICLES:
            end += 1
        stop = end
        while stop < len(tokens) and stop - end < 5 and tokens[stop] not in _PHRASE_ENDS:
            stop += 1
        span = tokens[end:stop]
        placed = {k: v for k, v in placements.items() if k != skip}
        found = mentioned_objects(span, domain, placed).placed
        if len(found) == 1:
            rest = (*tokens[:at], ",", *tokens[stop:])
            return found[0], placements[found[0]], rest
    return None


# ---------------------------------------------------------------- places


@dataclass(frozen=True, slots=True)
class Relative:
    """A place said relative to `start` ("one lower"); `location` is None where the layout has
    no such place (below the bottom shelf, or a location outside the layout)."""

    phrase: str
    start: str
    location: str | None


def relative_place(tokens: Sequence[str], domain: Domain, start: str) -> Relative | None:
    """The first relative move the text says, resolved from `start` in the domain's layout."""
    for phrase, move in vocabulary().relative:
        at = find(tokens, phrase)
        if at < 0:
            continue
        after = at + len(phrase)
        if len(phrase) == 1 and after < len(tokens) and tokens[after] != ",":
            continue  # "the lower rack" names a place; "no, lower" moves
        return Relative(" ".join(phrase), start, _moved(domain, start, move))
    return None


def _moved(domain: Domain, start: str, move: Move) -> str | None:
    position = domain.position(start)
    if position is None:
        return None
    row, column = position
    if isinstance(move, tuple):
        return domain.at_position(row + move[0], column + move[1])
    if move == "other side":
        mirrored = len(domain.layout[row]) - 1 - column
        return domain.at_position(row, mirrored) if mirrored != column else None
    mirrored = len(domain.layout) - 1 - row  # "other row"
    return domain.at_position(mirrored, column) if mirrored != row else None


# ---------------------------------------------------------------- values


@dataclass(frozen=True, slots=True)
class Heard:
    """A value the person named for a feature, which the object does not have."""

    feature: str
    heard: str
    actual: str


_NEGATIONS = frozenset({"not", "no", "never", "nor", "neither"})


def _negated(tokens: Sequence[str], at: int) -> bool:
    """Whether a negation comes before `at` in its clause ("not because it's glass")."""
    start = at
    while start > 0 and tokens[start - 1] != ",":
        start -= 1
    return bool(_NEGATIONS & set(tokens[start:at]))


def value_not_had(
    tokens: Sequence[str], domain: Domain, obj: DomainObject, features: Sequence[str]
) -> Heard | None:
    """The first offered feature for which the text names another value than `obj`'s, and not
    `obj`'s own ("because it's glass" about a plastic plate), unless the value is negated."""
    for feature in features:
        own = obj.value(feature)
        if any(_says(tokens, u) for u in _value_units(own)):
            continue
        for value in domain.feature(feature).values:
            if value == own:
                continue
            for unit in _value_units(value):
                at = _position(tokens, unit)
                if at >= 0 and not _negated(tokens, at):
                    return Heard(feature, value, own)
    return None
