"""The robot acts on what it read: the right object, no re-asking the unsure, what it heard and
understood said back (through `turns`, grounding only)."""

from __future__ import annotations

import inference as inf
from dialogue.sessions import turns
from dialogue.sessions.session import Session, SessionSettings, creation_event
from tests.dialogue.sessions.conftest import GROUNDING, new_session, placed, with_question

CUP, BOWL, PLATE = "yellow glass cup", "red ceramic bowl", "purple plastic plate"
FEATURES = ("color", "material", "type")


def chat(session: Session, text: str) -> turns.Turn:
    return turns.chat(session, text, GROUNDING)


def types(turn: turns.Turn) -> list[str]:
    return [e.type for e in turn.events]


def test_a_correction_naming_another_object_moves_that_object_not_the_proposal():
    session = placed(new_session(), {CUP: "Q1", BOWL: "Q3"})
    turn = chat(session, "actually, the red bowl goes on the top rack, right")
    corrected = [e.payload for e in turn.events if e.type == "corrected"]
    assert [(c["object"], c["robot"], c["human"]) for c in corrected] == [(BOWL, "Q3", "Q2")]
    assert corrected[0]["act"]["kind"] == "correction"
    assert turn.session.placements == {CUP: "Q1", BOWL: "Q2"}
    assert turn.session.proposal is not None and turn.session.proposal[0] == PLATE
    assert turn.replies[0].text == f"Got it: the {BOWL} goes on the right of the top rack."


def test_a_correction_while_a_question_is_pending_ends_the_question_first():
    session = with_question(inf.FeatureQuestion(PLATE, FEATURES))
    session.placements[BOWL] = "Q3"
    turn = chat(session, "no wait, the red bowl goes on the bottom rack, right")
    assert types(turn)[:2] == ["answered", "corrected"]
    answered = turn.events[0].payload
    assert answered["evidence"] == {"value": None} and answered["reask"] is False
    assert turn.session.placements[BOWL] == "Q4"


def test_an_object_not_placed_is_asked_about_never_applied():
    session = placed(new_session(), {CUP: "Q1"})
    turn = chat(session, "the black pot goes on the bottom rack, left")
    assert types(turn) == ["said"]
    assert turn.events[0].payload["meaning"] == "which object"
    assert turn.session.placements == {CUP: "Q1"}
    assert "black metal pot has not been placed" in turn.replies[0].text
    session = placed(new_session(order=(CUP, "red glass cup", PLATE)), {CUP: "Q1"})
    session = placed(session, {"red glass cup": "Q2"})
    turn = chat(session, "no, the cup goes on the bottom rack, right")
    assert types(turn) == ["said"]
    assert turn.replies[0].text in (
        f"Which one do you mean: the {CUP} or the red glass cup?",
        f"Which one do you mean: the red glass cup or the {CUP}?",
    )


def test_the_reply_to_which_one_needs_no_place_and_survives_a_replay():
    session = placed(new_session(order=(CUP, "red glass cup", PLATE)), {CUP: "Q1"})
    session = placed(session, {"red glass cup": "Q2"})
    turn = chat(session, "no, the cup goes on the bottom rack, right")
    assert turn.events[0].payload["which_location"] == "Q4"
    replayed = session.copy()  # the state a replay of the log rebuilds
    for event in turn.events:
        replayed.apply(event)
    assert replayed.which_location == "Q4"
    turn = chat(turn.session, "the red one")
    corrected = [e.payload for e in turn.events if e.type == "corrected"]
    assert [(c["object"], c["robot"], c["human"]) for c in corrected] == [
        ("red glass cup", "Q2", "Q4")
    ]
    assert turn.session.placements["red glass cup"] == "Q4"
    assert turn.session.placements[CUP] == "Q1"
    assert turn.session.which_location is None


def test_a_reply_to_which_one_naming_another_place_is_read_afresh():
    session = placed(new_session(order=(CUP, "red glass cup", PLATE)), {CUP: "Q1"})
    session = placed(session, {"red glass cup": "Q2"})
    turn = chat(session, "no, the cup goes on the bottom rack, right")
    turn = chat(turn.session, "the yellow cup goes on the bottom rack, left")
    corrected = [e.payload for e in turn.events if e.type == "corrected"]
    assert [(c["object"], c["human"]) for c in corrected] == [(CUP, "Q3")]


def test_not_knowing_ends_the_question_without_evidence_and_moves_on():
    for text in ("I don't know", "not sure", "dunno really"):
        session = with_question(inf.FeatureQuestion(CUP, FEATURES))
        before = session.last_belief
        turn = chat(session, text)
        assert types(turn) == ["answered", "proposed"], text
        answered = turn.events[0].payload
        assert answered["unsure"] is True and answered["evidence"] == {"value": None}
        assert turn.session.pending is None
        assert turn.session.last_belief == before
        assert turn.replies[0].text == "Okay, you're not sure. I'll learn from what you do."


def test_a_value_the_object_does_not_have_is_said_back_and_a_yes_answers():
    session = with_question(inf.FeatureQuestion(PLATE, FEATURES))
    before = session.last_belief
    turn = chat(session, "because it's glass")
    assert turn.replies[0].kind == "reask"
    assert turn.replies[0].text == (
        "The purple plastic plate is plastic, not glass: did you mean its material?"
    )
    assert turn.session.last_belief == before and turn.session.pending is not None
    assert turn.events[0].payload["act"]["heard"] == {
        "feature": "material",
        "value": "glass",
        "actual": "plastic",
    }
    turn = chat(turn.session, "yes")
    assert turn.events[0].payload["evidence"]["value"] == ["material"]
    assert turn.replies[0].text == "Got it: the material matters, not the color or the type."


def test_after_an_answer_the_robot_says_what_it_understood():
    session = with_question(inf.FeatureQuestion(CUP, FEATURES))
    assert chat(session, "it was the colour and the type").replies[0].text == (
        "Got it: the color and the type matter, not the material."
    )
    assert chat(session, "none of them").replies[0].text == (
        "Got it: none of the color, the material and the type mattered."
    )
    state = with_question(inf.StateQuestion(CUP, "Q1"))
    assert chat(state, "yes").replies[0].text == (
        f"Got it: the {CUP} is right on the left of the top rack."
    )
    structured = turns.answer_structured(session, frozenset({"material"}), GROUNDING)
    assert structured.replies[0].text == "Got it: the material matters, not the color or the type."


def test_relative_corrections_move_by_the_layout_or_ask():
    session = new_session("pantry")  # the large cereal box on the top shelf
    turn = chat(session, "no, one lower")
    corrected = [e.payload for e in turn.events if e.type == "corrected"]
    assert [(c["robot"], c["human"]) for c in corrected] == [("top", "middle")]
    turn = chat(session, "no, one higher")
    assert types(turn) == ["said"] and turn.session.awaiting_location
    assert turn.replies[0].text.startswith('I can\'t find a place "one higher" from the top shelf.')


def test_a_chat_log_replays_to_the_same_belief():
    created = creation_event(inf.load_domain("dishwasher"), SessionSettings(policy="always"))
    begun = turns.begin(Session.replay("ab" * 16, [created]))
    session, events = begun.session, list(begun.events)
    texts = ("no, one lower", "because it's glass", "no", "the cup goes top right", "not sure")
    for text in texts:
        turn = chat(session, text)
        events += turn.events
        session = turn.session
    kinds = {e.payload["act"]["kind"] for e in events if "act" in e.payload}
    assert {"correction", "answer", "unsure"} <= kinds
    again = Session.replay("ab" * 16, [created, *events])
    assert again.last_belief == session.last_belief
    assert again.placements == session.placements


def test_no_question_reads_as_if_the_robot_had_not_seen_the_move():
    """The issue's case: right after a red bowl went to the bottom rack, no "do red items go on
    the top rack?"; every hypothesis the robot may ask names a place holding the bottom rack,
    left, and is still open."""
    session = new_session(policy="always", order=(BOWL, "red glass cup", CUP, PLATE))
    assert session.proposal is not None and session.proposal[0] == BOWL
    robot = session.proposal[1]
    moved = turns.observe(
        session, "correction" if robot != "Q3" else "acceptance", BOWL, "Q3", GROUNDING
    ).session
    ranked = moved.ranked_questions(BOWL, after_feedback=True)
    hypotheses = [s.question for s in ranked if isinstance(s.question, inf.HypothesisQuestion)]
    assert hypotheses  # "do red items go on the bottom rack?" is still asked about
    assert all("Q3" in q.locations for q in hypotheses)
    assert all(any(n not in moved.placements for n in q.covers) for q in hypotheses)
    targets = {(q.condition, q.target) for q in hypotheses}
    assert ((("color", "red"),), "bottom rack") in targets
    assert ((("color", "red"),), "top rack") not in targets
