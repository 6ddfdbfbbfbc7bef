"""A turn's budget: past it, the wording is the template and the reading grounding alone, and the
log says which. A model whose calls block until released makes "busy" and "slow" exact, so
nothing here depends on the machine's speed (the latencies are measured by evals.load_test)."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

import inference as inf
from dialogue.parsing import AskConfirm, Calibration, ModelParser, ParseContext
from dialogue.sessions import turns
from dialogue.sessions.budget import RESERVE_S, TurnBudget
from dialogue.sessions.language import Language
from tests.dialogue.sessions.conftest import new_session
from tests.held_model import HeldModel

DOMAIN = inf.load_domain("dishwasher")
CUP = DOMAIN.object("yellow glass cup")
CONTEXT = ParseContext.from_domain(DOMAIN, CUP)
ASKED = AskConfirm("I'll put the yellow glass cup on the top rack, left. Is that right?")
UNSURE = "I reckon that works"  # grounding finds neither yes nor no: the model is asked


def test_a_spent_budget_reads_by_grounding_and_says_so():
    model = HeldModel()
    language = Language(model, turn_budget_s=2.0)
    spent = TurnBudget(2.0, time.monotonic() - 2.0)
    reading = language.read(UNSURE, ASKED, CONTEXT, spent)
    assert reading.by == "grounding" and "budget" in reading.reason
    assert not model.entered.is_set()  # the model was never asked


def test_a_busy_model_is_waited_for_only_while_a_reading_could_still_finish():
    model = HeldModel()
    language = Language(model, turn_budget_s=1.0)
    holder = threading.Thread(target=language.read, args=(UNSURE, ASKED, CONTEXT))
    holder.start()
    try:
        assert model.entered.wait(timeout=10)
        started = time.monotonic()
        reading = language.read(UNSURE, ASKED, CONTEXT, language.budget(started))
        waited = time.monotonic() - started
    finally:
        model.release.set()
        holder.join(timeout=30)
    assert reading.by == "grounding" and "busy" in reading.reason
    # It waited for the slot, but not past what a reading could still use (and never 30 s).
    assert waited < 1.0 - RESERVE_S


def test_with_time_left_the_model_reads_and_its_time_is_learnt():
    model = HeldModel()
    model.release.set()
    language = Language(model, turn_budget_s=5.0)
    reading = language.read(UNSURE, ASKED, CONTEXT)
    assert reading.by == "model" and model.entered.is_set()
    # With a calibration whose gate lets grounding's sure readings stand, "yes" is grounding's
    # alone, and the log says why.
    gated = Language(model, turn_budget_s=5.0, parser=ModelParser(model, Calibration(gate=0.8)))
    assert gated.read("yes", ASKED, CONTEXT).reason == "grounding was sure"


def test_a_question_is_worded_by_the_template_once_the_budget_is_spent():
    model = HeldModel()
    model.release.set()
    language = Language(model, turn_budget_s=2.0)
    question = inf.FeatureQuestion(CUP.name, ("color", "material", "type"))
    phrased = language.phrase(question, DOMAIN, 0, TurnBudget(2.0, time.monotonic() - 1.9))
    assert phrased.path == "template" and "budget" in phrased.reason
    assert not model.entered.is_set()


def held(language: Language, model: HeldModel, work: Any) -> Any:
    """`work()` while another request holds the model."""
    holder = threading.Thread(target=language.read, args=(UNSURE, ASKED, CONTEXT))
    holder.start()
    try:
        assert model.entered.wait(timeout=10)
        return work()
    finally:
        model.release.set()
        holder.join(timeout=30)


def test_a_chat_turn_words_its_question_by_template_when_the_model_is_held():
    model = HeldModel()
    # A calibration that has the model read every answer grounding is not certain of, so the
    # place answer waits on the busy model (the shipped gate lets grounding decide it alone).
    reads_all = ModelParser(model, Calibration(gate=1.0))
    language = Language(model, turn_budget_s=0.9, parser=reads_all)
    session = new_session(policy="always")
    turn = held(language, model, lambda: turns.chat(session, "the top rack, right", language))
    by_type = {e.type: e.payload for e in turn.events}
    read = by_type["corrected"]["act"]["read"]
    assert read["by"] == "grounding" and "busy" in read["reason"]
    assert by_type["asked"]["path"] == "template"
    assert "budget" in by_type["asked"]["reason"] or "busy" in by_type["asked"]["reason"]


def test_a_chat_turn_does_not_guess_when_grounding_stands_in_for_a_held_model():
    """ "somewhere up top" is the top rack's left or right: the model would say which; without
    it the robot asks again rather than pick one, and the log says why."""
    model = HeldModel()
    language = Language(model, turn_budget_s=0.9)
    session = new_session()
    text = "on the right I guess"
    turn = held(language, model, lambda: turns.chat(session, text, language))
    assert [e.type for e in turn.events] == ["said"]
    read = turn.events[0].payload["act"]["read"]
    assert read["by"] == "grounding" and "busy" in read["reason"]
    assert turn.replies[0].kind == "reask" and turn.session.placements == {}
    # With the model free, the same message is read by it.
    model.release.set()
    turn = turns.chat(session, text, language)
    assert turn.events[0].payload["act"]["read"]["by"] == "model"


@pytest.mark.parametrize("seconds", [0.0, -1.0])
def test_a_budget_must_be_positive(seconds):
    with pytest.raises(ValueError, match="budget must be positive"):
        TurnBudget(seconds, 0.0)
    with pytest.raises(ValueError, match="turn_budget_s must be positive"):
        Language(None, turn_budget_s=seconds)


def test_a_slow_model_is_skipped_and_tried_again_once_its_time_has_relaxed():
    model = HeldModel()
    model.release.set()
    language = Language(model, turn_budget_s=1.5)
    # As if the last reading took 5 s (a loaded machine): no reading can finish in 1.5 s.
    language._read_estimate_s, language._estimated_at = 5.0, time.monotonic()
    assert language.read(UNSURE, ASKED, CONTEXT).by == "grounding"
    assert not model.entered.is_set()
    # A minute later the estimate has relaxed (half-life 10 s), and the model is asked again.
    language._estimated_at -= 60.0
    assert language.read_estimate_s() < 0.6
    assert language.read(UNSURE, ASKED, CONTEXT).by == "model"


def test_a_model_call_that_outlives_the_budget_is_not_waited_for():
    """The model cannot be cut short: the turn answers by grounding at its budget, and the call
    finishes on the model's thread and frees the model then."""
    model = HeldModel()
    language = Language(model, turn_budget_s=1.0)
    started = time.monotonic()
    reading = language.read(UNSURE, ASKED, CONTEXT, language.budget(started))
    waited = time.monotonic() - started
    assert model.entered.is_set()  # it was asked
    assert reading.by == "grounding" and "did not finish" in reading.reason
    assert waited < 1.0  # not the 30 s the held call would take
    model.release.set()
    assert language.read(UNSURE, ASKED, CONTEXT).by == "model"


def test_a_question_is_prepared_in_the_background_and_only_when_the_model_is_free():
    from dialogue.model.fake import PrepareCall

    model = HeldModel()
    language = Language(model, turn_budget_s=5.0)

    def prepare_while_held() -> float:
        started = time.monotonic()
        language.prepare(ASKED, CONTEXT)  # the model is busy: not queued behind it
        return time.monotonic() - started

    assert held(language, model, prepare_while_held) < 0.5
    assert not any(isinstance(c, PrepareCall) for c in model.calls)
    language.prepare(ASKED, CONTEXT)  # free now: runs on the model's thread
    language._pool.shutdown(wait=True)
    assert sum(isinstance(c, PrepareCall) for c in model.calls) == 1
