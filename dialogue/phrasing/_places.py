"""How the robot names places in a sentence and lists options: "in the whites basket", "on the
left of the top rack", "top rack left, top rack right, or bottom rack left".

A location's phrase comes from its domain file (`"in"`); without one it is built from the label:
a label that starts with a preposition is a phrase already ("under the sink"), otherwise the
label's head noun (its last word before any "of", "by", "next to"...) picks "in" for containers
and "on" for everything else.
"""

from __future__ import annotations

from collections.abc import Sequence

from dialogue.lexicon import lexicon
from inference.domain import Domain, Location

_LEX = lexicon()


def location_phrase(location: Location) -> str:
    """The phrase that says an object is at `location`: the domain's own, or the default."""
    return location.in_phrase or default_phrase(location.label)


def place_phrase(domain: Domain, location_id: str) -> str:
    """`location_phrase` of a location by id ("in the whites basket")."""
    return location_phrase(domain.location(location_id))


def target_phrase(target: str, domain: Domain) -> str:
    """The phrase for a hypothesis question's target: a location's label (its own phrase, if the
    domain gives one) or a group's name ("on the top rack")."""
    for location in domain.locations:
        if location.label == target:
            return location_phrase(location)
    return default_phrase(target)


def default_phrase(label: str) -> str:
    words = list_form(label).lower().split()
    if not words:
        return label
    if words[0] in _LEX.place_prepositions:
        return label  # "under the sink", "next to the door"
    head = words[-1]
    for i, word in enumerate(words[1:], start=1):
        if word in _LEX.place_prepositions:
            head = words[i - 1]
            break
    inside = head in _LEX.container_words or _singular(head) in _LEX.container_words
    article = "" if words[0] in ("the", "a", "an") else "the "
    return f"{'in' if inside else 'on'} {article}{label}"


def list_form(label: str) -> str:
    """A label as an item of a comma list: its own commas dropped ("top rack left")."""
    return " ".join(label.replace(",", " ").split())


def spoken_list(items: Sequence[str], conjunction: str) -> str:
    """Items joined as in speech: "color, material or type"; when any item has several words,
    with a comma before the conjunction too ("top rack left, top rack right, or bottom rack
    left"), so that the last two items do not run together. Commas inside an item are dropped."""
    words = [list_form(item) for item in items]
    if not words:
        raise ValueError("spoken_list needs at least one item")
    if len(words) == 1:
        return words[0]
    if len(words) == 2:
        return f"{words[0]} {conjunction} {words[1]}"
    serial = "," if any(" " in w for w in words) else ""
    return f"{', '.join(words[:-1])}{serial} {conjunction} {words[-1]}"


def places_list(domain: Domain, conjunction: str = "or") -> str:
    """Every location's label as one spoken list."""
    return spoken_list([loc.label for loc in domain.locations], conjunction)


def _singular(word: str) -> str:
    for ending, replacement in (("ies", "y"), ("xes", "x"), ("ses", "s"), ("s", "")):
        if word.endswith(ending):
            return word[: -len(ending)] + replacement
    return word
