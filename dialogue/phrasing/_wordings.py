"""Natural wordings of a structured question: what the phrasing adapter learned to write.

Each kind has several frames, so the fine-tuned model learns a spread of ways to ask rather than
one sentence to copy; the training corpus (`training/corpus.py`) keeps a wording only if it
passes `validate`, the same rules a model's wording must pass before anyone sees it. At run time
the frames are the decoder's hints (`phrase_question`): guesses it checks against the model, so
they speed up decoding without choosing a word. No frame comes from an eval set.
"""

from __future__ import annotations

import numpy as np

from dialogue.phrasing._places import place_phrase, spoken_list, target_phrase
from dialogue.phrasing._templates import _items_phrase, _plural_name, feature_display, possessive
from inference.domain import Domain
from inference.evidence import (
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)


class _Words:
    """The pieces a frame fills in for one object: its name, pronouns and verb forms."""

    def __init__(self, name: str, rng: np.random.Generator | None) -> None:
        plural = _plural_name(name)
        words = name.split()
        # Now and then the object is named by its head noun alone ("the mug"), as people do;
        # without a generator, always by its full name.
        can_shorten = len(words) > 1 and "of" not in words
        short = words[-1] if can_shorten and rng is not None and rng.random() < 0.3 else name
        self.obj = short
        self.poss = possessive(short)
        self.its = "their" if plural else "its"
        self.it_goes = "they go" if plural else "it goes"
        self.goes = "go" if plural else "goes"
        self.does = "do" if plural else "does"
        self.is_ = "are" if plural else "is"
        self.plural = plural


def _feature(q: FeatureQuestion, w: _Words) -> list[str]:
    names = [feature_display(f) for f in q.features]
    if len(names) == 1:
        f = names[0]
        return [
            f"Did the {f} of the {w.obj} matter for where {w.it_goes}?",
            f"Does the {w.poss} {f} matter for where {w.it_goes}?",
            f"Was it the {f} of the {w.obj} that mattered?",
            f"Did {w.its} {f} decide where the {w.obj} {w.goes}?",
            f"Is the {f} what decides where the {w.obj} {w.goes}?",
            f"Does the {f} of the {w.obj} make a difference?",
        ]
    options = spoken_list(names, "or")
    return [
        f"Was it the {w.poss} {options} that decided where {w.it_goes}?",
        f"What decided where the {w.obj} {w.goes}: {w.its} {options}?",
        f"Did the {w.poss} {options} decide where {w.it_goes}?",
        f"Which of these mattered for the {w.obj}: {w.its} {options}?",
        f"Why {w.does} the {w.obj} go there: because of {w.its} {options}?",
        f"What made you choose that spot for the {w.obj}: {w.its} {options}?",
        f"Was it {w.its} {options} that mattered for the {w.obj}?",
        f"For the {w.obj}, which mattered: {w.its} {options}?",
        f"Which made the difference for the {w.obj}: {w.its} {options}?",
    ]


def _hypothesis(q: HypothesisQuestion, domain: Domain) -> list[str]:
    where = target_phrase(q.target, domain)
    if not q.condition:
        return [
            f"Does everything go {where}?",
            f"Should everything go {where}?",
            f"Does everything belong {where}?",
            f"Should I put everything {where}?",
            f"Would you keep everything {where}?",
        ]
    items = _items_phrase(q.condition, domain)
    return [
        f"Should {items} go {where}?",
        f"Do {items} belong {where}?",
        f"Are {items} kept {where}?",
        f"Would you put {items} {where}?",
        f"Should I put {items} {where}?",
        f"Do {items} go {where}?",
        f"Do you keep {items} {where}?",
    ]


def _state(q: StateQuestion, domain: Domain, w: _Words) -> list[str]:
    where = place_phrase(domain, q.location)
    frames = [
        f"{w.does.capitalize()} the {w.obj} belong {where}?",
        f"Should the {w.obj} go {where}?",
        f"{w.is_.capitalize()} the {w.obj} in the right place {where}?",
        f"Did I put the {w.obj} in the right place {where}?",
        f"Should I keep the {w.obj} {where}?",
        f"{w.is_.capitalize()} the {w.obj} meant to be {where}?",
    ]
    if not w.plural:
        frames.append(f"Is it right to keep the {w.obj} {where}?")
    return frames


def _location(w: _Words) -> list[str]:
    return [
        f"Where should the {w.obj} go?",
        f"Where would you like me to put the {w.obj}?",
        f"Where {w.does} the {w.obj} belong?",
        f"Where should I put the {w.obj}?",
        f"Where do you want the {w.obj}?",
        f"Where {w.is_} the {w.obj} kept?",
        f"Where should I keep the {w.obj}?",
    ]


def wordings(
    question: Question, domain: Domain, rng: np.random.Generator | None = None
) -> list[str]:
    """Every frame's wording of `question` (the object named in full, or by its head noun as
    `rng` draws it)."""
    if isinstance(question, HypothesisQuestion):
        return _hypothesis(question, domain)
    w = _Words(question.object, rng)
    if isinstance(question, FeatureQuestion):
        return _feature(question, w)
    if isinstance(question, StateQuestion):
        return _state(question, domain, w)
    if isinstance(question, LocationQuestion):
        return _location(w)
    raise TypeError(f"not a question: {question!r}")
