"""The session's one door to the language model: word a question, read an answer, in a budget.

Everything the model says is recorded in the session log by the caller, so replaying a log never
calls the model and always gives the same belief. Each step spends from the turn's budget
(`TurnBudget`) and says which path it took: the model, or the template / grounding alone when
the model was not needed, was busy past the budget, or the budget was spent.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, TypeVar

from dialogue.model.seam import LanguageModel
from dialogue.parsing import (
    Asked,
    GroundedParser,
    LMParser,
    ModelParser,
    ParseContext,
    ParsedAnswer,
    ground,
)
from dialogue.phrasing import PhrasedQuestion, phrase_question, template_text
from dialogue.sessions.budget import DEFAULT_TURN_BUDGET_S, TurnBudget
from inference.domain import Domain
from inference.evidence import Question

ReadBy = Literal["grounding", "model"]
T = TypeVar("T")

logger = logging.getLogger(__name__)

# The model's time to word a question (sampling stops there) and the least worth starting.
PHRASE_TIME_S = 0.9
MIN_PHRASE_S = 0.3
# A first guess at a model reading's time, until readings are measured (then a running mean).
FIRST_READ_ESTIMATE_S = 0.5
# A slow estimate relaxes back to the first guess with this half-life: once the machine was too
# busy for the model, nothing would be measured again to say it is free.
ESTIMATE_HALF_LIFE_S = 10.0
# Grounding standing in for the model is taken at its word only from even odds up: "up top"
# is the left or the right of the top rack, and guessing one would not be listening.
FALLBACK_SURE = 0.5


@dataclass(frozen=True, slots=True)
class Reading:
    """One reading of a message against what was asked: by which path, why, and how long."""

    parsed: ParsedAnswer
    by: ReadBy
    reason: str
    seconds: float
    # Grounding stood in for the model (busy, or the budget spent): its unsure guesses are
    # not to be taken as readings.
    fallback: bool = False

    def trace(self) -> dict[str, object]:
        """What the session log records of the reading."""
        return {"by": self.by, "reason": self.reason, "seconds": round(self.seconds, 4)}

    @property
    def value(self) -> object:
        """The reading's value; None (unclear) for a fallback's guess below even odds."""
        if self.fallback and self.parsed.probability(self.parsed.value) < FALLBACK_SURE:
            return None
        return self.parsed.value


class Language:
    """Phrasing and parsing with a model, or templates and grounding alone when `model` is None."""

    def __init__(
        self,
        model: LanguageModel | None,
        *,
        phrase_with_model: bool = True,
        concurrency: int = 1,
        phrase_wait_s: float = 1.0,
        turn_budget_s: float = DEFAULT_TURN_BUDGET_S,
        parser: LMParser | ModelParser | None = None,
        prepare_readings: bool = True,
    ) -> None:
        if phrase_wait_s < 0:
            raise ValueError(f"phrase_wait_s must be >= 0, got {phrase_wait_s!r}")
        if not turn_budget_s > 0:
            raise ValueError(f"turn_budget_s must be positive, got {turn_budget_s!r}")
        self.model = model
        # Bounds how many requests use the model at once; the rest wait in their worker thread.
        self._slots = threading.BoundedSemaphore(concurrency)
        # A robot should not wait long for the wording of a question: past this, the template.
        self.phrase_wait_s = phrase_wait_s
        self.phrase_with_model = phrase_with_model and model is not None
        self.turn_budget_s = turn_budget_s
        self.prepare_readings = prepare_readings
        # The model reads every answer that grounding does not decide alone (`ModelParser`):
        # with the service's `PairedModel`, through the parser adapter's copy of the weights.
        self._parser: LMParser | ModelParser | None = (
            parser if parser is not None else (ModelParser(model) if model is not None else None)
        )
        self._grounded = GroundedParser()
        # A running mean of how long a model reading takes here, now: a reading is started only
        # when it can finish within the budget.
        self._read_estimate_s = FIRST_READ_ESTIMATE_S
        self._estimated_at = time.monotonic()
        # The model's calls run here, so a turn can stop waiting for one at its budget.
        self._pool = ThreadPoolExecutor(max_workers=concurrency, thread_name_prefix="model")

    @property
    def name(self) -> str:
        return self.model.name if self.model is not None else "grounding only"

    def budget(self, started: float | None = None) -> TurnBudget:
        """This language's turn budget, from `started` (`time.monotonic()`) or from now."""
        return TurnBudget.start(self.turn_budget_s, started)

    # ---------------------------------------------------------------- wording

    def phrase(
        self, question: Question, domain: Domain, seed: int, budget: TurnBudget | None = None
    ) -> PhrasedQuestion:
        if self.model is None or not self.phrase_with_model:
            return _template(question, domain, "phrasing by template")
        budget = budget if budget is not None else self.budget()
        left = budget.left_s()
        if left < MIN_PHRASE_S:
            reason = f"the turn's budget of {budget.total_s:g} s was spent: phrasing by template"
            return _template(question, domain, reason)
        wait = min(self.phrase_wait_s, left - MIN_PHRASE_S)
        if not self._slots.acquire(timeout=wait):
            reason = f"the model was busy for {wait:.2g} s: phrasing by template"
            return _template(question, domain, reason)
        seconds = min(PHRASE_TIME_S, budget.left_s())
        if seconds < MIN_PHRASE_S:
            self._slots.release()
            reason = (
                f"the turn's budget of {budget.total_s:g} s was spent waiting for the model: "
                "phrasing by template"
            )
            return _template(question, domain, reason)
        model = self.model
        future = self._in_slot(
            lambda: phrase_question(question, domain, model, rng_seed=seed, time_budget_s=seconds)
        )
        try:
            return future.result(timeout=max(budget.left_s(), 0.0))
        except TimeoutError:
            reason = (
                f"the model did not finish within the turn's budget of {budget.total_s:g} s: "
                "phrasing by template"
            )
            return _template(question, domain, reason)

    # ---------------------------------------------------------------- reading

    def read(
        self, text: str, asked: Asked, context: ParseContext, budget: TurnBudget | None = None
    ) -> Reading:
        """Read `text` as an answer to `asked`: grounding, and the model where grounding is
        unsure and the budget allows (it waits for the model only while a reading can still
        finish within the budget)."""
        started = time.monotonic()
        if self._parser is None:
            return self._by_grounding(text, asked, context, "no model", started)
        if not self._parser.needs_model(ground(text, asked, context)):
            return self._by_grounding(text, asked, context, "grounding was sure", started)
        budget = budget if budget is not None else self.budget()
        wait = budget.left_s() - self.read_estimate_s()
        if wait < 0:
            reason = f"the turn's budget of {budget.total_s:g} s was spent: grounding only"
            return self._by_grounding(text, asked, context, reason, started, fallback=True)
        if not self._slots.acquire(timeout=wait):
            reason = f"the model was busy past the turn's budget ({wait:.2g} s): grounding only"
            return self._by_grounding(text, asked, context, reason, started, fallback=True)
        parser = self._parser

        def timed() -> ParsedAnswer:
            began = time.monotonic()
            parsed = parser.parse(text, asked, context)
            self._read_estimate_s = 0.7 * self.read_estimate_s() + 0.3 * (time.monotonic() - began)
            self._estimated_at = time.monotonic()
            return parsed

        future = self._in_slot(timed)
        try:
            parsed = future.result(timeout=max(budget.left_s(), 0.0))
        except TimeoutError:
            reason = (
                f"the model did not finish within the turn's budget of {budget.total_s:g} s: "
                "grounding only"
            )
            return self._by_grounding(text, asked, context, reason, started, fallback=True)
        return Reading(parsed, "model", "grounding was unsure", time.monotonic() - started)

    def prepare(self, asked: Asked, context: ParseContext) -> None:
        """Let the model do its part of reading an answer to `asked` before the answer arrives
        (`ModelParser.prepare`): in the background, and only when the model is free now, so it
        never delays a turn; what a reading reads does not depend on it."""
        parser = self._parser
        if parser is None or not self.prepare_readings:
            return
        if not self._slots.acquire(blocking=False):
            return
        future = self._in_slot(lambda: parser.prepare(asked, context))
        future.add_done_callback(_log_failure)

    def _in_slot(self, work: Callable[[], T]) -> Future[T]:
        """Run `work` on the model's own thread, releasing the slot (acquired by the caller)
        when it is done: a turn waits for it only within its budget, and a call that outlives
        the budget finishes there, its result unused (a model call cannot be cut short)."""
        try:
            future = self._pool.submit(work)
        except BaseException:
            self._slots.release()
            raise
        future.add_done_callback(lambda _: self._slots.release())
        return future

    def read_estimate_s(self) -> float:
        """How long a model reading is expected to take now (see ESTIMATE_HALF_LIFE_S)."""
        excess = self._read_estimate_s - FIRST_READ_ESTIMATE_S
        if excess <= 0:
            return self._read_estimate_s
        age = time.monotonic() - self._estimated_at
        return FIRST_READ_ESTIMATE_S + excess * float(0.5 ** (age / ESTIMATE_HALF_LIFE_S))

    def parse(self, text: str, asked: Asked, context: ParseContext) -> ParsedAnswer:
        """The reading alone (a fresh budget)."""
        return self.read(text, asked, context).parsed

    def _by_grounding(
        self,
        text: str,
        asked: Asked,
        context: ParseContext,
        reason: str,
        started: float,
        fallback: bool = False,
    ) -> Reading:
        parsed = self._grounded.parse(text, asked, context)
        return Reading(parsed, "grounding", reason, time.monotonic() - started, fallback)


def _log_failure(future: Future[None]) -> None:
    """A failed preparation costs the next reading its head start, nothing more: logged."""
    error = future.exception()
    if error is not None:
        logger.warning("preparing a reading failed: %s: %s", type(error).__name__, error)


def _template(question: Question, domain: Domain, reason: str) -> PhrasedQuestion:
    text = template_text(question, domain)
    return PhrasedQuestion(question, text, "template", reason, text)
