"""The dialogue act with the real model (SmolLM2 on the CPU): one reading per message, the
model's reading acted on, and the budget keeping the model out when it is spent."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import Any

import pytest

from dialogue.model.seam import LanguageModel
from dialogue.sessions import turns
from dialogue.sessions.language import Language
from tests.dialogue.sessions.conftest import new_session, placed, with_question

pytestmark = pytest.mark.model

# The tests are about what is read and done, not how fast: a loaded 2-core machine may take
# many seconds for a model call, so the budget is generous except where it is the point.
PATIENT_S = 120.0


@cache
def real_model() -> LanguageModel:
    from dialogue.model.torch_backend import load_serving_model

    return load_serving_model()


class Counted:
    """The real model (the service's pair: base and parser adapter), counting its readings."""

    def __init__(self, inner: LanguageModel) -> None:
        self.inner = inner
        self.name = inner.name
        self.reads = 0

    def score(self, prefix: str, prompt: str, continuations: Sequence[str]) -> list[float]:
        self.reads += 1
        return self.inner.score(prefix, prompt, continuations)

    def classify(
        self, prefix: str, segments: Sequence[str], choices: Sequence[Sequence[str]]
    ) -> list[list[float]]:
        self.reads += 1
        return self.inner.classify(prefix, segments, choices)

    def prepare(self, prefix: str, text: str) -> None:
        self.inner.prepare(prefix, text)

    def generate(self, prefix: str, prompt: str, **kwargs: Any) -> Any:
        return self.inner.generate(prefix, prompt, **kwargs)


def language(budget_s: float = PATIENT_S) -> tuple[Language, Counted]:
    counted = Counted(real_model())
    return Language(counted, phrase_with_model=False, turn_budget_s=budget_s), counted


def test_a_message_grounding_cannot_read_is_read_by_the_model_once():
    lang, counted = language()
    turn = turns.chat(new_session(), "I reckon that works", lang)
    assert counted.reads == 1  # before: once as a location, once as yes/no
    act = turn.events[0].payload["act"]
    assert act["read"]["by"] == "model"
    assert act["kind"] in ("acceptance", "correction", "question", "other")


def test_the_models_reading_of_a_place_is_acted_on():
    """'on the right I guess': grounding cannot tell the top rack's right from the bottom's;
    the model's pick is acted on, and it is on the right."""
    lang, counted = language()
    turn = turns.chat(new_session(), "on the right I guess", lang)
    assert counted.reads == 1
    event = turn.events[0]
    assert event.payload["act"]["read"]["by"] == "model"
    if event.type == "corrected":
        assert event.payload["human"] in ("Q2", "Q4")  # top rack, right / bottom rack, right
    else:
        assert event.type == "said"  # unclear to the model too: asked again, nothing applied


def test_with_the_model_a_correction_naming_another_object_moves_that_object():
    lang, _ = language()
    session = placed(new_session(), {"yellow glass cup": "Q1", "red ceramic bowl": "Q3"})
    turn = turns.chat(session, "actually, the red bowl goes on the top rack, right", lang)
    corrected = [e.payload for e in turn.events if e.type == "corrected"]
    assert [(c["object"], c["human"]) for c in corrected] == [("red ceramic bowl", "Q2")]
    assert turn.session.proposal is not None
    assert turn.session.proposal[0] == "purple plastic plate"


def test_not_knowing_ends_the_question_and_never_reaches_the_model():
    import inference as inf

    lang, counted = language()
    session = with_question(inf.FeatureQuestion("yellow glass cup", ("color", "material", "type")))
    turn = turns.chat(session, "dunno really", lang)
    assert counted.reads == 0
    assert turn.events[0].payload["unsure"] is True
    assert turn.events[0].payload["evidence"] == {"value": None}
    assert turn.session.pending is None


def test_a_spent_budget_keeps_the_model_out():
    lang, counted = language(budget_s=0.2)
    turn = turns.chat(new_session(), "I reckon that works", lang)
    assert counted.reads == 0
    read = turn.events[0].payload["act"]["read"]
    assert read["by"] == "grounding" and "budget" in read["reason"]
