"""A domain's layout: where its locations sit, for relative words ("one lower")."""

from __future__ import annotations

import inference as inf
from tests.conftest import small_domain_json


def test_rows_give_positions_and_neighbours():
    domain = inf.load_domain("dishwasher")
    assert domain.layout == (("Q1", "Q2"), ("Q3", "Q4"))
    assert domain.position("Q3") == (1, 0)
    assert domain.at_position(1, 1) == "Q4"
    assert domain.at_position(2, 0) is None and domain.at_position(0, -1) is None


def test_an_order_is_one_column_top_to_bottom_and_may_leave_locations_out():
    domain = inf.load_domain("pantry")
    assert domain.layout == (("top",), ("middle",), ("bottom",))
    assert domain.position("middle") == (1, 0)
    assert domain.position("door") is None  # the door rack is not on the shelves


def test_layout_round_trips_and_is_optional():
    data = small_domain_json(n_locations=3)
    assert inf.parse_domain(data).layout == ()
    assert "layout" not in inf.domain_to_json(inf.parse_domain(data))
    data["layout"] = {"order": ["L2", "L0", "L1"]}
    domain = inf.parse_domain(data)
    again = inf.parse_domain(inf.domain_to_json(domain))
    assert again == domain and again.layout == (("L2",), ("L0",), ("L1",))
    assert domain.with_hypotheses(domain.hypotheses).layout == domain.layout
