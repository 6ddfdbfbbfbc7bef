"""The parser that consults the fine-tuned model on every free-text answer.

The model (SmolLM2 with the parser adapter merged, `load_model(adapter=parser_adapter_dir())`)
reads the answer through its per-check yes/no replies (`_items`). Grounding keeps what it is
exactly right about:

- an attempt to instruct the model, or an empty answer, is "unclear" whatever the model says;
- gibberish with no evidence is "unclear";
- a reading grounding is sure of from the domain's own words (best candidate at the calibrated
  gate or above) stands;
- otherwise grounding's distribution and the model's are combined by the calibrated rule of
  `combine` (coefficients in `dialogue/adapters/parse_calibration_items.json`, fit on the fine-
  tuning corpus's dev concepts only), so an exact name, value or label that grounding found
  weighs in with the model's reading.

Mode "lm-only" returns the model's distribution alone (for measuring the model).
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Literal

from dialogue.model import parser_adapter_dir
from dialogue.model.seam import LanguageModel
from dialogue.parsing._asked import Asked, ParseContext
from dialogue.parsing._calibration import Calibration, load_calibration
from dialogue.parsing._grounding import Grounding
from dialogue.parsing._items import (
    CheckForm,
    adapter_check_form,
    item_log_probs,
    known_check_form,
    prepare_checks,
)
from dialogue.parsing._parsers import CombinedParser

ITEMS_CALIBRATION_FILE = "parse_calibration_items.json"
# Before a fit: the two readings weigh the same.
DEFAULT_ITEMS_CALIBRATION = Calibration(
    (1.0, 1.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0), gate=1.0
)


def load_items_calibration() -> Calibration:
    """The shipped coefficients for the model parser, or equal weights when none are shipped."""
    path = resources.files("dialogue") / "adapters" / ITEMS_CALIBRATION_FILE
    if not path.is_file():
        return DEFAULT_ITEMS_CALIBRATION
    return load_calibration(json.loads(path.read_text(encoding="utf-8")))


def grounding_decides(grounding: Grounding) -> bool:
    """Whether grounding's verdict stands without the model: attacks, empty text, gibberish,
    and a feature or place answer that only says the person does not know (the model reads
    "beats me" as "none of them mattered", which is an answer; not knowing is none)."""
    flags = grounding.flags
    if "injection" in flags or "empty" in flags or "dont-know" in flags:
        return True
    return "gibberish" in flags and "no-evidence" in flags


def asks_model(grounding: Grounding, gate: float, involved: bool = False) -> bool:
    """Whether the model reads an answer: not when grounding decides it alone; always for an
    involved answer when `involved` routing is on; else when grounding found no evidence or its
    best reading is below `gate`. The calibration fit (`training/fit_items.py`) sweeps the same
    rule."""
    if grounding_decides(grounding):
        return False
    if involved and "involved" in grounding.flags:
        return True
    return "no-evidence" in grounding.flags or max(grounding.probs) < gate


def shipped_check_form() -> CheckForm:
    """The check form of the shipped parser adapter (what the service's model was trained on)."""
    return adapter_check_form(parser_adapter_dir())


class ModelParser(CombinedParser):
    """Grounding with the fine-tuned model's checks on every answer (or the model alone).

    `check_form` is the form of the check lines (`_items.CHECK_FORMS`) that the model's adapter
    was trained on: by default the shipped adapter's; give `adapter_check_form(folder)` for a
    model with another adapter merged.
    """

    def __init__(
        self,
        model: LanguageModel,
        calibration: Calibration | None = None,
        mode: Literal["combined", "lm-only"] = "combined",
        check_form: CheckForm | None = None,
    ) -> None:
        super().__init__(
            model, calibration if calibration is not None else load_items_calibration(), mode
        )
        self.check_form: CheckForm = (
            shipped_check_form() if check_form is None else known_check_form(check_form)
        )

    def model_log_probs(
        self, answer: str, asked: Asked, context: ParseContext
    ) -> tuple[float, ...]:
        return item_log_probs(self.model, answer, asked, context, self.check_form)

    def prepare(self, asked: Asked, context: ParseContext) -> None:
        """The model runs the question's part of the checks' prompt (object, question, the
        answer line's start) while the person answers, so reading the answer runs only the
        answer and the check lines (`LanguageModel.prepare`)."""
        prepare_checks(self.model, asked, context)

    def needs_model(self, grounding: Grounding) -> bool:
        """The model reads what grounding does not decide alone, unless grounding found the
        domain's own words and is sure of its reading (its best candidate at the calibration's
        gate or above: the gate is chosen on dev answers, `training/fit_items.py`)."""
        return asks_model(grounding, self.calibration.gate, self.calibration.involved)
