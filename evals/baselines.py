"""Baseline answer parsers with the interface of `dialogue.parsing`'s, for side-by-side reports.

- `SubstringParser`: what the seed prototype did: a feature counts when its name occurs in the
  answer; yes/no by the first word; a location when its label or id occurs.
- `ZeroShotParser`: the model alone, instructions but no examples and no grounding, scoring
  every candidate label as a continuation.
"""

from __future__ import annotations

import math

from dialogue.model.seam import LanguageModel, chatml
from dialogue.parsing import (
    END_OF_TURN,
    AskConfirm,
    Asked,
    AskFeatures,
    ParseContext,
    ParsedAnswer,
    candidate_label,
    candidates,
    make_parsed,
    normalise,
    prompt_parts,
)

__all__ = ["SubstringParser", "ZeroShotParser"]

_CONFIDENT = 0.9


def _one_hot(asked: Asked, index: int) -> ParsedAnswer:
    n = len(candidates(asked))
    rest = (1 - _CONFIDENT) / (n - 1)
    return make_parsed(asked, [_CONFIDENT if i == index else rest for i in range(n)])


class SubstringParser:
    """Exact substring matching of names, as the seed prototype does."""

    name = "substring"

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        text = answer.lower()
        cands = candidates(asked)
        if isinstance(asked, AskFeatures):
            found = tuple(sorted(f for f in asked.features if f.lower() in text))
            return _one_hot(asked, cands.index(found))
        if isinstance(asked, AskConfirm):
            words = normalise(answer)
            first = words[0] if words else ""
            if first in ("yes", "yeah", "yep"):
                return _one_hot(asked, cands.index("yes"))
            if first in ("no", "nope"):
                return _one_hot(asked, cands.index("no"))
            return _one_hot(asked, cands.index("unsure"))
        for loc_id, label in asked.locations:
            if label.lower() in text or loc_id.lower() in text.split():
                return _one_hot(asked, cands.index(loc_id))
        return _one_hot(asked, cands.index(None))


class ZeroShotParser:
    """The model with instructions only: no few-shot examples, no grounding."""

    name = "zero-shot"

    def __init__(self, model: LanguageModel) -> None:
        self.model = model

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        few_shot_prefix, prompt = prompt_parts(answer, asked, context)
        del few_shot_prefix
        system = _INSTRUCTIONS[asked.kind]
        prefix = chatml((("system", system),), add_generation_prompt=False)
        labels = [candidate_label(asked, c) + END_OF_TURN for c in candidates(asked)]
        scores = self.model.score(prefix, prompt, labels)
        top = max(scores)
        return make_parsed(asked, [math.exp(s - top) for s in scores])


_INSTRUCTIONS = {
    "features": "Reply with the features the person's answer says mattered, separated by "
    "commas, or 'none', or 'unclear' if the answer does not answer the question.",
    "confirm": "Reply 'yes', 'no' or 'unsure' for the person's answer, or 'unclear' if it does "
    "not answer the question.",
    "location": "Reply with the place the person's answer names, copied from the list, or "
    "'unclear' if it names none.",
}
