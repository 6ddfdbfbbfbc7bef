"""How places are named in the robot's sentences and how options are listed.

A location's `"in"` phrase from its domain file wins; without one the phrase is built from the
label. Lists never put a label's own commas inside the comma list.
"""

from __future__ import annotations

import json
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

import inference as inf
from dialogue.phrasing import (
    location_phrase,
    place_phrase,
    places_list,
    reask_text,
    spoken_list,
    template_text,
)
from dialogue.sessions.language import Language
from dialogue.sessions.session import Session, SessionSettings, creation_event
from dialogue.sessions.turns import begin, chat, observe
from tests.conftest import small_domain_json


def _domain(locations: list[dict[str, str]]) -> inf.Domain:
    data = small_domain_json(n_values=(2,), n_locations=len(locations))
    data["locations"] = locations
    data["location_groups"] = {}
    data["hypotheses"] = {"family": "all-trees"}
    return inf.parse_domain(data, source="places.json")


@pytest.mark.parametrize(
    ("label", "phrase"),
    [
        ("whites basket", "in the whites basket"),
        ("delicates bag", "in the delicates bag"),
        ("top shelf", "on the top shelf"),
        ("top rack, left", "on the top rack, left"),
        ("drawer next to the sink", "in the drawer next to the sink"),
        ("hanging basket by the back door", "in the hanging basket by the back door"),
        ("top of the bookcase", "on the top of the bookcase"),
        ("floor by the door", "on the floor by the door"),
        ("under the sink", "under the sink"),
        ("the big boxes", "in the big boxes"),
    ],
)
def test_a_location_without_its_own_phrase_gets_one_from_its_label(label, phrase):
    domain = _domain([{"id": "A", "label": label}, {"id": "B", "label": "spare shelf"}])
    assert domain.location("A").in_phrase == ""
    assert place_phrase(domain, "A") == phrase


def test_the_domain_files_own_phrase_is_used_and_round_trips():
    domain = _domain(
        [
            {"id": "A", "label": "whites basket", "in": "into the basket for whites"},
            {"id": "B", "label": "second shelf"},
        ]
    )
    assert domain.location("A") == inf.Location("A", "whites basket", "into the basket for whites")
    assert location_phrase(domain.location("A")) == "into the basket for whites"
    assert place_phrase(domain, "B") == "on the second shelf"
    written = inf.domain_to_json(domain)
    assert written["locations"] == [
        {"id": "A", "label": "whites basket", "in": "into the basket for whites"},
        {"id": "B", "label": "second shelf"},
    ]
    assert inf.parse_domain(json.loads(json.dumps(written))) == domain


def test_a_phrase_that_names_another_place_is_refused():
    with pytest.raises(inf.DomainError) as raised:
        _domain(
            [
                {"id": "A", "label": "whites basket", "in": "in the darks basket"},
                {"id": "B", "label": "darks basket"},
            ]
        )
    assert str(raised.value) == (
        "places.json: at locations[0].in: 'in the darks basket' does not name the place: "
        "it lacks ['whites'] of the label 'whites basket'"
    )


def test_the_shipped_dishwasher_says_which_side_of_which_rack():
    dishwasher = inf.load_domain("dishwasher")
    assert place_phrase(dishwasher, "Q4") == "on the right of the bottom rack"
    state = inf.StateQuestion("red ceramic bowl", "Q4")
    assert template_text(state, dishwasher) == (
        "Is the red ceramic bowl placed correctly on the right of the bottom rack?"
    )
    laundry = inf.load_domain("laundry")
    assert [location_phrase(loc) for loc in laundry.locations] == [
        "in the whites basket",
        "in the darks basket",
        "in the colours basket",
        "in the delicates bag",
    ]


@pytest.mark.parametrize(
    ("items", "expected"),
    [
        (["color"], "color"),
        (["color", "type"], "color or type"),
        (["color", "material", "type"], "color, material or type"),
        (["top rack, left", "top rack, right"], "top rack left or top rack right"),
        (
            ["top rack, left", "top rack, right", "bottom rack, left"],
            "top rack left, top rack right, or bottom rack left",
        ),
        (["top shelf", "middle shelf", "door rack"], "top shelf, middle shelf, or door rack"),
    ],
)
def test_lists_read_as_spoken(items, expected):
    assert spoken_list(items, "or") == expected


@given(
    st.lists(
        st.lists(
            st.sampled_from(["top", "rack", "left", "shelf", "bin"]), min_size=1, max_size=3
        ).map(lambda words: ", ".join(words)),
        min_size=2,
        max_size=8,
    )
)
def test_a_list_has_one_comma_between_items_and_none_inside_them(labels):
    text = spoken_list(labels, "or")
    items = [" ".join(label.replace(",", " ").split()) for label in labels]
    serial = len(items) > 2 and any(" " in item for item in items)
    assert text.count(",") == (len(items) - 1 if serial else max(len(items) - 2, 0))
    assert re.split(r",? or |, ", text) == items


def test_the_reask_lists_the_places_without_their_inner_commas():
    dishwasher = inf.load_domain("dishwasher")
    assert places_list(dishwasher) == (
        "top rack left, top rack right, bottom rack left, or bottom rack right"
    )
    text = reask_text(inf.LocationQuestion("yellow glass cup"), dishwasher)
    assert text.endswith(
        "The places are: top rack left, top rack right, bottom rack left, or bottom rack right."
    )


def _session(domain_name: str, policy: str = "never") -> Session:
    domain = inf.load_domain(domain_name)
    first = creation_event(domain, SessionSettings(policy=policy), None)
    return Session.replay("s", [first])


def test_the_robot_says_in_the_basket_and_stores_what_it_said():
    turn = begin(_session("laundry"))
    proposal = turn.replies[0]
    obj, where = proposal.proposal or ("", "")
    said = place_phrase(turn.session.domain, where)
    assert proposal.text == f"I'll put the {obj} {said}. Is that right?"
    assert " in the " in proposal.text and " on the " not in proposal.text
    proposed = turn.events[-1]
    assert proposed.type == "proposed" and proposed.payload["text"] == proposal.text


def test_a_correction_is_acknowledged_with_the_places_phrase():
    session = _session("laundry")
    turn = begin(session)
    for event in turn.events:
        session.apply(event)
    obj, robot = session.proposal or ("", "")
    other = next(loc.id for loc in session.domain.locations if loc.id != robot)
    corrected = observe(session, "correction", obj, other, Language(None))
    ack = corrected.replies[0].text
    assert ack == f"Got it: the {obj} goes {place_phrase(session.domain, other)}."
    assert "on the " not in ack


def test_an_unclear_reply_to_a_proposal_lists_the_places_without_inner_commas():
    session = _session("dishwasher")
    for event in begin(session).events:
        session.apply(event)
    obj, robot = session.proposal or ("", "")
    turn = chat(session, "qwzx vbnm", Language(None))
    assert [r.kind for r in turn.replies] == ["reask"]
    assert turn.replies[0].text == (
        f"Sorry, I didn't catch that. Should the {obj} stay {place_phrase(session.domain, robot)}"
        ", or go somewhere else (top rack left, top rack right, bottom rack left, or bottom rack "
        "right)?"
    )
