"""The session's one door to the language model: word a question, read an answer.

Everything the model says is recorded in the session log by the caller, so replaying a log never
calls the model and always gives the same belief.
"""

from __future__ import annotations

import threading

from dialogue.model.seam import LanguageModel
from dialogue.parsing import (
    Asked,
    GroundedParser,
    ModelParser,
    ParseContext,
    ParsedAnswer,
)
from dialogue.phrasing import PhrasedQuestion, phrase_question, template_text
from inference.domain import Domain
from inference.evidence import Question


class Language:
    """Phrasing and parsing with a model, or templates and grounding alone when `model` is None."""

    def __init__(
        self,
        model: LanguageModel | None,
        *,
        phrase_with_model: bool = True,
        concurrency: int = 1,
        phrase_wait_s: float = 1.0,
    ) -> None:
        if phrase_wait_s < 0:
            raise ValueError(f"phrase_wait_s must be >= 0, got {phrase_wait_s!r}")
        self.model = model
        # Bounds how many requests use the model at once; the rest wait in their worker thread.
        self._slots = threading.BoundedSemaphore(concurrency)
        # A robot should not wait long for the wording of a question: past this, the template.
        self.phrase_wait_s = phrase_wait_s
        self.phrase_with_model = phrase_with_model and model is not None
        # The model reads every answer that grounding does not decide alone (`ModelParser`):
        # with the service's `PairedModel`, through the parser adapter's copy of the weights.
        self._parser: ModelParser | GroundedParser = (
            ModelParser(model) if model is not None else GroundedParser()
        )

    @property
    def name(self) -> str:
        return self.model.name if self.model is not None else "grounding only"

    def phrase(self, question: Question, domain: Domain, seed: int) -> PhrasedQuestion:
        if self.model is None or not self.phrase_with_model:
            text = template_text(question, domain)
            return PhrasedQuestion(question, text, "template", "phrasing by template", text)
        if not self._slots.acquire(timeout=self.phrase_wait_s):
            text = template_text(question, domain)
            reason = f"the model was busy for {self.phrase_wait_s:g} s: phrasing by template"
            return PhrasedQuestion(question, text, "template", reason, text)
        try:
            return phrase_question(question, domain, self.model, rng_seed=seed)
        finally:
            self._slots.release()

    def parse(self, text: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        if self.model is None:
            return self._parser.parse(text, asked, context)
        with self._slots:
            return self._parser.parse(text, asked, context)
