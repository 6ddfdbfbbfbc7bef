"""Read a person's free-text answer into a closed structure, with a probability for every reading.

Two stages, combined by a small calibrated rule:

1. **Grounding** (`ground`) is pure and deterministic. It normalises the text, finds mentions of
   the offered features (by name, synonym, value or typo of one), negation and its scope
   ("not the colour", "the colour doesn't matter"), none/all answers, self-corrections, yes/no/
   unsure words, location-label words, and answers that cannot be read (gibberish, "can you
   repeat", attempts to instruct the model). It gives a distribution over every candidate.
2. **The language model** (optional), in one of two readers: `ModelParser` asks the fine-tuned
   model (the parser adapter merged into SmolLM2) one yes/no check per feature, location or
   answer on every answer (`_items`); `LMParser` scores every candidate's label as a
   continuation of a few-shot prompt, when grounding is unsure. Both prompts have a fixed prefix
   (cached by the model), so only the per-answer part is computed.

The two are combined as softmax(w_ground * log P_ground + w_lm * log P_lm + biases), with
coefficients fit on templated synthetic answers (`dialogue/adapters/parse_calibration.json`).

The output is `ParsedAnswer`, a frozen pydantic model validated on construction: its value and
every candidate lie in the closed set the question allows, and the probabilities are a
distribution with no candidate at exactly 0 or 1. `to_answer` is the one conversion to the
core's `inference.evidence.Answer`.
"""

from __future__ import annotations

from dialogue.parsing._asked import (
    MAX_ANSWER_CHARS,
    NONE_LABEL,
    PROBABILITY_FLOOR,
    UNCLEAR_LABEL,
    AskConfirm,
    Asked,
    AskFeatures,
    AskLocation,
    CandidateValue,
    Kind,
    ParseContext,
    ParseError,
    asked_for,
)
from dialogue.parsing._calibration import (
    CALIBRATION_FILE,
    Calibration,
    combine,
    load_calibration,
)
from dialogue.parsing._grounding import Grounding, ground
from dialogue.parsing._items import (
    CHECK_FORMS,
    CheckForm,
    adapter_check_form,
    check_adapter_prompts,
    check_log_probs,
    checks,
    distribution,
    item_log_probs,
    prompt_fingerprint,
)
from dialogue.parsing._lm import END_OF_TURN, candidate_label, lm_log_probs, prompt_parts
from dialogue.parsing._model_parser import ModelParser, grounding_decides, load_items_calibration
from dialogue.parsing._normalise import normalise
from dialogue.parsing._output import (
    ParsedAnswer,
    candidates,
    expected_label,
    make_parsed,
    to_answer,
)
from dialogue.parsing._parsers import AnswerParser, GroundedParser, LMParser, parse_answer
from dialogue.parsing._tables import concepts_of

__all__ = [
    "CALIBRATION_FILE",
    "CHECK_FORMS",
    "END_OF_TURN",
    "MAX_ANSWER_CHARS",
    "NONE_LABEL",
    "PROBABILITY_FLOOR",
    "UNCLEAR_LABEL",
    "AnswerParser",
    "AskConfirm",
    "AskFeatures",
    "AskLocation",
    "Asked",
    "Calibration",
    "CandidateValue",
    "CheckForm",
    "GroundedParser",
    "Grounding",
    "Kind",
    "LMParser",
    "ModelParser",
    "ParseContext",
    "ParseError",
    "ParsedAnswer",
    "asked_for",
    "candidate_label",
    "candidates",
    "adapter_check_form",
    "check_adapter_prompts",
    "check_log_probs",
    "checks",
    "combine",
    "concepts_of",
    "distribution",
    "expected_label",
    "ground",
    "grounding_decides",
    "item_log_probs",
    "lm_log_probs",
    "load_calibration",
    "load_items_calibration",
    "make_parsed",
    "normalise",
    "parse_answer",
    "prompt_fingerprint",
    "prompt_parts",
    "to_answer",
]
