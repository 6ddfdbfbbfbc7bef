"""Random long sessions through the REST service: structured answers, no request gets a 5xx.

The domain is the issue's: the `all-trees` dishwasher family with 62 objects, sent inline, with
policy `always`, random corrections, acceptances and answers, and now and then a bad request.
"""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

import inference as inf
from dialogue.service import create_app
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language


def inline_family(n_objects: int, seed: int) -> dict:
    base = inf.load_domain("dishwasher-all-trees")
    every = list(base.all_objects())
    pick = sorted(np.random.default_rng(seed).choice(len(every), n_objects, replace=False))
    domain = inf.Domain(
        "dishwasher-62",
        base.features,
        base.locations,
        tuple(every[i] for i in pick),
        base.hypotheses,
        base.location_groups,
    )
    return inf.domain_to_json(domain)


@pytest.fixture
def client(tmp_path):
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'long.db'}", load_model=False)
    with TestClient(
        create_app(settings, language=Language(None)), base_url="http://127.0.0.1"
    ) as c:
        yield c


def structured_answer(question: dict, locations: list[str], rng) -> dict:
    options = question["options"]
    if question["kind"] == "feature":
        offered = options["features"]
        return {"features": [f for f in offered if rng.random() < 0.4]}
    if question["kind"] == "location":
        return {"location": locations[int(rng.integers(len(locations)))]}
    return {"answer": ["yes", "no", "unsure"][int(rng.integers(3))]}


def checked(response):
    assert response.status_code < 500, response.text
    return response


@pytest.mark.parametrize("seed", [0, 1])
def test_a_random_long_family_session_never_gets_a_5xx(client, seed):
    rng = np.random.default_rng(seed)
    domain = inline_family(62, seed)
    locations = [loc["id"] for loc in domain["locations"]]
    r = checked(client.post("/v1/sessions", json={"domain": domain, "policy": {"name": "always"}}))
    assert r.status_code == 201
    session = r.json()["session"]
    sid = session["id"]
    answers = hypothesis = 0
    for _ in range(400):
        if session["pending_question"] is not None:
            body = structured_answer(session["pending_question"], locations, rng)
            r = checked(client.post(f"/v1/sessions/{sid}/answers", json=body))
            answers += r.status_code == 200
            hypothesis += (
                r.status_code == 200 and session["pending_question"]["kind"] == "hypothesis"
            )
        elif session["proposal"] is not None:
            obj, robot = session["proposal"]["object"], session["proposal"]["location"]
            if rng.random() < 0.5:
                body = {"kind": "acceptance", "object": obj}
            else:
                others = [loc for loc in locations if loc != robot]
                body = {"kind": "correction", "object": obj, "location": rng.choice(others)}
            r = checked(client.post(f"/v1/sessions/{sid}/observations", json=body))
        else:
            break
        if r.status_code == 200:
            session = r.json()["session"]
        if rng.random() < 0.1:  # a bad request now and then: refused, never a 5xx
            bad = {"kind": "correction", "object": session["domain"]["objects"][0]["name"]}
            bad["location"] = "Q99"
            assert (
                400
                <= checked(client.post(f"/v1/sessions/{sid}/observations", json=bad)).status_code
                < 500
            )
        if rng.random() < 0.2:
            checked(client.get(f"/v1/sessions/{sid}/questions"))
    assert answers >= 30 and hypothesis >= 5, (answers, hypothesis)
    assert session["proposal"] is None and len(session["placements"]) == 62  # it ran to the end
    belief = checked(client.get(f"/v1/sessions/{sid}/belief")).json()
    assert 0.0 <= belief["dropped_mass_bound"] <= 1.0
    assert sum(b["probability"] for b in belief["bars"]) == pytest.approx(1.0)
