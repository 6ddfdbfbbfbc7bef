"""Turn a structured question into a short English question, with the model or a template.

The model words with the phrasing adapter merged (`dialogue/adapters/phrasing-lora`, trained by
`clarify train-phrasing` on questions over made-up domains, `dialogue.phrasing.training`). Its
prompt is short: the instructions for the question's kind, then the object, the choices and the
template's draft, with no few-shot examples. It samples a few candidates in one batch, and each
candidate must pass `validate`: it is one short question, it names the object, and it offers
exactly what the structured question offers. The valid candidate with the best log-likelihood
per token wins; when none is valid the deterministic `template_text` is used. Either way the
result records the path taken and why.

Places are named by `place_phrase` ("in the whites basket": the domain's own `"in"` phrase, or
one built from the label) and options listed by `spoken_list`, in questions and in the robot's
other replies alike.

Nothing downstream sees raw model text: a candidate only becomes `PhrasedQuestion.text` after it
passes every rule.
"""

from __future__ import annotations

from dialogue.phrasing._places import (
    location_phrase,
    place_phrase,
    places_list,
    spoken_list,
    target_phrase,
)
from dialogue.phrasing._prompt import (
    Candidate,
    PhrasedQuestion,
    PhrasingPath,
    choose,
    phrase_prompt,
    phrase_question,
)
from dialogue.phrasing._templates import PhrasingError, reask_text, template_text
from dialogue.phrasing._validation import MAX_WORDS, Failure, Rule, validate

__all__ = [
    "MAX_WORDS",
    "Candidate",
    "Failure",
    "PhrasedQuestion",
    "PhrasingError",
    "PhrasingPath",
    "Rule",
    "choose",
    "location_phrase",
    "place_phrase",
    "places_list",
    "spoken_list",
    "target_phrase",
    "phrase_prompt",
    "phrase_question",
    "reask_text",
    "template_text",
    "validate",
]
