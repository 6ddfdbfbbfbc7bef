"""The parsers: grounding alone, or grounding combined with the model."""

from __future__ import annotations

import math
from typing import Literal, Protocol

from dialogue.model.seam import LanguageModel
from dialogue.parsing._asked import Asked, ParseContext, ParseError
from dialogue.parsing._calibration import Calibration, combine, load_calibration
from dialogue.parsing._grounding import Grounding, ground
from dialogue.parsing._lm import lm_log_probs
from dialogue.parsing._output import ParsedAnswer, make_parsed


class AnswerParser(Protocol):
    """Anything that reads an answer into the closed set (the parsers here and the baselines)."""

    name: str

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer: ...


class GroundedParser:
    """Grounding alone: no model, deterministic, fast."""

    name = "grounded"

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        g = ground(answer, asked, context)
        return make_parsed(asked, g.probs)


class CombinedParser:
    """Grounding combined with a model's reading (mode 'combined'), or the model alone (mode
    'lm-only', for measuring the model). Subclasses say how the model reads an answer and
    when grounding's verdict stands without it."""

    def __init__(
        self,
        model: LanguageModel,
        calibration: Calibration,
        mode: Literal["combined", "lm-only"],
    ) -> None:
        if mode not in ("combined", "lm-only"):
            raise ParseError(f"mode must be 'combined' or 'lm-only', got {mode!r}")
        self.model = model
        self.calibration = calibration
        self.mode = mode
        self.name = "lm" if mode == "combined" else "lm-only"

    def model_log_probs(
        self, answer: str, asked: Asked, context: ParseContext
    ) -> tuple[float, ...]:
        raise NotImplementedError

    def needs_model(self, grounding: Grounding) -> bool:
        raise NotImplementedError

    def prepare(self, asked: Asked, context: ParseContext) -> None:
        """Work the model can do on a question before its answer arrives: none, unless a parser
        says what (the result of `parse` never depends on it)."""

    def parse(self, answer: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        if self.mode == "lm-only":
            lm = self.model_log_probs(answer, asked, context)
            return make_parsed(asked, [math.exp(x) for x in lm])
        g = ground(answer, asked, context)
        if not self.needs_model(g):
            return make_parsed(asked, g.probs)
        lm = self.model_log_probs(answer, asked, context)
        logs = combine(asked, g.log_probs, lm, self.calibration.for_answer(asked.kind, g.flags))
        return make_parsed(asked, [math.exp(x) for x in logs])


class LMParser(CombinedParser):
    """Grounding combined with the model's few-shot candidate log-likelihoods, consulted only
    when grounding found nothing or is unsure (or the model's scores alone, mode 'lm-only').

    Attempts to instruct the model never reach a reading other than "unclear": grounding flags
    them and the combination keeps that verdict regardless of the model.
    """

    def __init__(
        self,
        model: LanguageModel,
        calibration: Calibration | None = None,
        mode: Literal["combined", "lm-only"] = "combined",
        gate: float | None = None,
    ) -> None:
        super().__init__(
            model, calibration if calibration is not None else load_calibration(), mode
        )
        self.gate = self.calibration.gate if gate is None else gate
        if not 0.0 <= self.gate <= 1.0:
            raise ParseError(f"gate must lie in [0, 1], got {self.gate}")

    def model_log_probs(
        self, answer: str, asked: Asked, context: ParseContext
    ) -> tuple[float, ...]:
        return lm_log_probs(self.model, answer, asked, context)

    def needs_model(self, grounding: Grounding) -> bool:
        """Whether the combination consults the model: grounding found nothing or is unsure."""
        if "injection" in grounding.flags or "empty" in grounding.flags:
            return False
        return "no-evidence" in grounding.flags or max(grounding.probs) < self.gate

    def features(
        self, answer: str, asked: Asked, context: ParseContext
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(grounding, model) normalised log-probabilities: the inputs of the combination."""
        g = ground(answer, asked, context)
        return g.log_probs, lm_log_probs(self.model, answer, asked, context)


def parse_answer(
    answer: str,
    asked: Asked,
    context: ParseContext,
    model: LanguageModel | None = None,
    calibration: Calibration | None = None,
) -> ParsedAnswer:
    """Parse one answer: with the model when given, else by grounding alone."""
    if model is None:
        return GroundedParser().parse(answer, asked, context)
    return LMParser(model, calibration).parse(answer, asked, context)
