"""Reading a message once, as a dialogue act with its slots (grounding only; the model's part is
in test_acts_real.py)."""

from __future__ import annotations

import pytest

import inference as inf
from dialogue.model.fake import ClassifyCall, FakeLanguageModel
from dialogue.parsing import Calibration, ModelParser
from dialogue.sessions import turns
from dialogue.sessions.acts import read_message
from dialogue.sessions.language import Language
from dialogue.sessions.reference import mentioned_objects, relative_place, value_not_had
from tests.dialogue.sessions.conftest import GROUNDING, new_session, placed, with_question

DISHWASHER = inf.load_domain("dishwasher")
CUP, BOWL, PLATE, MUG = (
    "yellow glass cup",
    "red ceramic bowl",
    "purple plastic plate",
    "blue glass mug",
)


def read(session, text, language=GROUNDING):
    return read_message(session, text, language, language.budget())


@pytest.mark.parametrize(
    ("text", "kind", "location"),
    [
        ("yes, that's the right spot", "acceptance", None),
        ("looks good", "acceptance", None),
        ("no, put it on the top rack on the right", "correction", "Q2"),
        ("no", "correction", None),
        ("why there?", "question", None),
        ("qwzx blorp", "other", None),
    ],
)
def test_feedback_on_the_proposal(text, kind, location):
    session = new_session()  # proposes the yellow glass cup at Q1
    act = read(session, text)
    assert (act.kind, act.object, act.location) == (kind, CUP, location)


def test_a_correction_naming_another_placed_object_is_about_that_object():
    session = placed(new_session(), {CUP: "Q1", BOWL: "Q3"})
    assert session.proposal is not None and session.proposal[0] == PLATE
    act = read(session, "actually, the red bowl goes on the top rack, right")
    assert (act.kind, act.object, act.location) == ("correction", BOWL, "Q2")
    # While a question about the plate is pending, too.
    asked = with_question(inf.FeatureQuestion(PLATE, ("color", "material")))
    asked.placements.update({CUP: "Q1", BOWL: "Q3"})
    act = read(asked, "actually, the red bowl goes on the top rack, right")
    assert (act.kind, act.object, act.location) == ("correction", BOWL, "Q2")


def test_an_object_that_cannot_be_meant_leaves_the_object_open():
    session = placed(new_session(), {CUP: "Q1", BOWL: "Q3"})
    act = read(session, "the black pot goes on the bottom rack, left")  # not placed yet
    assert act.kind == "correction" and act.object is None
    assert act.named == ("black metal pot",) and act.candidates == ()
    session = placed(new_session(order=(CUP, "red glass cup", PLATE)), {CUP: "Q1"})
    session = placed(session, {"red glass cup": "Q2"})
    act = read(session, "no, the cup goes on the bottom rack, right")
    assert act.kind == "correction" and act.object is None
    assert set(act.candidates) == {CUP, "red glass cup"}


def test_an_answer_about_values_is_not_a_correction_of_objects_with_them():
    session = with_question(inf.FeatureQuestion(PLATE, ("color", "material", "type")))
    session.placements.update({CUP: "Q1", MUG: "Q2"})
    act = read(session, "glass things go on the top rack")
    assert act.kind != "correction"


@pytest.mark.parametrize(
    "text",
    ["I don't know", "dunno really", "not sure", "no idea", "I'm not sure", "skip", "pass"],
)
def test_not_knowing_is_unsure(text):
    session = with_question(inf.FeatureQuestion(CUP, ("color", "material", "type")))
    assert read(session, text).kind == "unsure"
    state = with_question(inf.StateQuestion(CUP, "Q1"))
    assert read(state, text).kind == "unsure"


def test_not_knowing_with_an_answer_is_the_answer():
    session = with_question(inf.FeatureQuestion(CUP, ("color", "material", "type")))
    act = read(session, "not sure, maybe the colour")
    assert act.kind == "answer" and act.answer is not None and act.answer.value == ("color",)


def test_a_value_the_object_does_not_have_is_heard_not_taken():
    session = with_question(inf.FeatureQuestion(PLATE, ("color", "material", "type")))
    act = read(session, "because it's glass")
    assert act.kind == "answer" and act.heard is not None
    assert (act.heard.feature, act.heard.heard, act.heard.actual) == (
        "material",
        "glass",
        "plastic",
    )
    assert act.suggest == ("material",)
    assert read(session, "because it's plastic").heard is None
    assert read(session, "not because it's glass, the colour").heard is None


@pytest.mark.parametrize(
    ("domain_name", "start", "text", "expected"),
    [
        ("pantry", "middle", "no, one lower", "bottom"),
        ("pantry", "middle", "one higher please", "top"),
        ("pantry", "bottom", "no, one lower", None),  # nothing below the bottom shelf
        ("pantry", "door", "one lower", None),  # the door rack is not on the shelves
        ("dishwasher", "Q1", "the other side", "Q2"),
        ("dishwasher", "Q4", "no, the other side", "Q3"),
        ("dishwasher", "Q1", "one lower", "Q3"),
        ("dishwasher", "Q2", "the other rack", "Q4"),
        ("dishwasher", "Q2", "one to the left", "Q1"),
        ("laundry", "whites", "one lower", None),  # no layout
    ],
)
def test_relative_places_resolve_against_the_layout(domain_name, start, text, expected):
    from dialogue.parsing import normalise

    domain = inf.load_domain(domain_name)
    found = relative_place(normalise(text), domain, start)
    assert found is not None and found.location == expected


def test_a_relative_correction_of_the_proposal_moves_from_where_it_was_proposed():
    session = new_session("pantry")
    assert session.proposal == ("large cereal box", "top")
    act = read(session, "no, one lower")
    assert (act.kind, act.location) == ("correction", "middle")
    assert act.relative is not None and act.relative.start == "top"
    act = read(session, "no, one higher")  # nothing above the top shelf: no place
    assert (act.kind, act.location) == ("correction", None)


def test_next_to_a_placed_object_is_its_place():
    session = placed(new_session(), {CUP: "Q1", BOWL: "Q4"})
    act = read(session, "put it next to the bowl")
    assert (act.kind, act.object, act.location, act.reference) == (
        "correction",
        PLATE,
        "Q4",
        BOWL,
    )


def test_mentions_prefer_the_object_named_most_fully():
    from dialogue.parsing import normalise

    found = mentioned_objects(normalise("the coffee cup"), DISHWASHER, {CUP: "Q1", MUG: "Q2"})
    assert found.named == (MUG,)
    found = mentioned_objects(normalise("the red cup"), DISHWASHER, {CUP: "Q1"})
    assert found.named == ("red glass cup",) and found.placed == ()
    plate = DISHWASHER.object(PLATE)
    assert value_not_had(normalise("it's wooden"), DISHWASHER, plate, ("material",)) is not None


def test_one_message_is_read_by_the_model_at_most_once():
    """ "I reckon that works" names no place and grounding finds no yes or no in it: the old
    turn read it as a location and then as yes/no, each with the model; one reading now."""
    model = FakeLanguageModel()
    language = Language(model, phrase_with_model=False)
    turns.chat(new_session(), "I reckon that works", language)
    assert sum(isinstance(c, ClassifyCall) for c in model.calls) == 1
    model.calls.clear()
    # A calibration whose gate lets grounding's sure readings stand: grounding is sure of "yes",
    # so no model call at all.
    gated = Language(
        model, phrase_with_model=False, parser=ModelParser(model, Calibration(gate=0.8))
    )
    turns.chat(new_session(), "yes", gated)
    assert model.calls == []
