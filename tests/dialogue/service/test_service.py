"""The REST service end to end, in process, with grounding-only parsing (no model weights).

The real model's part of the service is covered in test_service_real.py.
"""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from dialogue.service.app import create_app
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language


def make_client(db_url: str, language: Language | None = None) -> TestClient:
    app = create_app(
        Settings(database_url=db_url, load_model=False), language=language or Language(None)
    )
    return TestClient(app, base_url="http://127.0.0.1")


@pytest.fixture
def db_url(tmp_path):
    return f"sqlite:///{tmp_path / 'clarify.db'}"


@pytest.fixture
def client(db_url):
    with make_client(db_url) as c:
        yield c


def new_session(client, **body):
    r = client.post("/v1/sessions", json={"domain": "dishwasher", **body})
    assert r.status_code == 201, r.text
    return r.json()


def test_create_session_proposes_the_first_object(client):
    turn = new_session(client)
    session = turn["session"]
    assert len(session["id"]) == 32
    assert session["proposal"]["object"] == "yellow glass cup"
    assert turn["messages"][0]["kind"] == "proposal"
    assert sum(b["probability"] for b in session["belief"]["bars"]) == pytest.approx(1.0)
    assert client.get(f"/v1/sessions/{session['id']}").json()["event_count"] == 2
    ids = [s["id"] for s in client.get("/v1/sessions").json()]
    assert session["id"] in ids


def test_inline_domain_and_its_errors(client):
    from inference import domain_to_json, load_domain

    inline = domain_to_json(load_domain("pantry"))
    r = client.post("/v1/sessions", json={"domain": inline})
    assert r.status_code == 201 and r.json()["session"]["domain"]["name"] == "pantry"
    inline["objects"][0]["features"]["size"] = "gigantic"
    r = client.post("/v1/sessions", json={"domain": inline})
    assert r.status_code == 422
    assert "objects[0].features.size" in r.json()["detail"] and "gigantic" in r.json()["detail"]
    assert len(client.get("/v1/sessions").json()) == 1  # the refused one was not stored


@pytest.mark.parametrize(
    "body",
    [
        {"domain": "kitchen-sink"},
        {"domain": "../etc/passwd"},
        {"domain": "dishwasher", "policy": {"name": "sometimes"}},
        {"domain": "dishwasher", "user_model": {"alpha": 1.5}},
        {"domain": "dishwasher", "objects": ["teapot"]},
        {"domain": "dishwasher", "surprise": 1},
    ],
)
def test_bad_session_requests_are_422(client, body):
    r = client.post("/v1/sessions", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"]


def test_chat_loop_correction_question_answer(client):
    sid = new_session(client)["session"]["id"]
    r = client.post(
        f"/v1/sessions/{sid}/messages", json={"text": "no, put it on the top rack on the right"}
    )
    assert r.status_code == 200
    body = r.json()
    assert body["session"]["placements"]["yellow glass cup"] == "Q2"
    question = body["session"]["pending_question"]
    assert question is not None and question["kind"] == "feature"
    assert [m["kind"] for m in body["messages"]] == ["ack", "question"]
    before = {b["label"]: b["probability"] for b in body["session"]["belief"]["bars"]}
    r = client.post(f"/v1/sessions/{sid}/messages", json={"text": "it was the material"})
    after = {b["label"]: b["probability"] for b in r.json()["session"]["belief"]["bars"]}
    assert r.json()["session"]["pending_question"] is None
    assert after["by material"] > before["by material"]
    assert r.json()["session"]["proposal"]["object"] == "red ceramic bowl"
    events = client.get(f"/v1/sessions/{sid}/events").json()
    assert [e["type"] for e in events] == [
        "created",
        "proposed",
        "corrected",
        "asked",
        "answered",
        "proposed",
    ]
    answered = events[4]["payload"]
    assert answered["text"] == "it was the material"
    assert answered["parse"]["value"] == ["material"]
    assert sum(p for _, p in answered["parse"]["probabilities"]) == pytest.approx(1.0)


def test_unclear_answer_is_reasked_and_changes_nothing(client):
    sid = new_session(client)["session"]["id"]
    body = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "correction", "object": "yellow glass cup", "location": "Q3"},
    ).json()
    assert body["session"]["pending_question"] is not None
    bars = body["session"]["belief"]["bars"]
    r = client.post(f"/v1/sessions/{sid}/messages", json={"text": "can you repeat that?"})
    assert r.json()["messages"][0]["kind"] == "reask"
    assert r.json()["session"]["belief"]["bars"] == bars
    assert r.json()["session"]["pending_question"] is not None


def test_acceptance_in_words(client):
    sid = new_session(client, policy={"name": "never"})["session"]["id"]
    r = client.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"})
    s = r.json()["session"]
    assert s["placements"] == {"yellow glass cup": "Q1"}
    assert s["proposal"]["object"] == "red ceramic bowl"


def test_structured_endpoints(client):
    sid = new_session(client)["session"]["id"]
    proposal = client.get(f"/v1/sessions/{sid}/proposal").json()
    assert sum(proposal["distribution"].values()) == pytest.approx(1.0)
    ranked = client.get(f"/v1/sessions/{sid}/questions").json()
    gains = [q["gain"] for q in ranked]
    assert gains == sorted(gains, reverse=True) and len(ranked) > 10
    client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "correction", "object": "yellow glass cup", "location": "Q3"},
    )
    r = client.post(f"/v1/sessions/{sid}/answers", json={"features": ["material"]})
    assert r.status_code == 200, r.text
    belief = client.get(f"/v1/sessions/{sid}/belief").json()
    assert set(belief["predictive"]) >= {"yellow glass cup", "red ceramic bowl"}


def test_error_statuses(client):
    sid = new_session(client, policy={"name": "never"})["session"]["id"]
    assert client.get("/v1/sessions/0123").status_code == 404
    r = client.post(f"/v1/sessions/{sid}/answers", json={"answer": "yes"})
    assert r.status_code == 409
    r = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "correction", "object": "teapot", "location": "Q1"},
    )
    assert r.status_code == 404 and "teapot" in r.json()["detail"]
    r = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "correction", "object": "yellow glass cup", "location": "Q9"},
    )
    assert r.status_code == 422 and "Q9" in r.json()["detail"]
    r = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "correction", "object": "red ceramic bowl", "location": "Q1"},
    )
    assert r.status_code == 422 and "not been placed" in r.json()["detail"]
    r = client.post(f"/v1/sessions/{sid}/messages", json={"text": "x" * 5000})
    assert r.status_code == 422
    r = client.post(f"/v1/sessions/{sid}/answers", json={})
    assert r.status_code == 422


def test_a_failing_request_never_half_applies(client):
    sid = new_session(client, policy={"name": "never"})["session"]["id"]
    client.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"})
    before = client.get(f"/v1/sessions/{sid}/events").json()
    # the first placement is a valid correction, the second names a bad location
    r = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "state", "placements": {"yellow glass cup": "Q4", "red ceramic bowl": "Q77"}},
    )
    assert r.status_code == 422
    assert client.get(f"/v1/sessions/{sid}/events").json() == before


def test_full_state_observation(client):
    sid = new_session(client, policy={"name": "never"})["session"]["id"]
    client.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"})
    r = client.post(
        f"/v1/sessions/{sid}/observations",
        json={"kind": "state", "placements": {"yellow glass cup": "Q2", "red ceramic bowl": "Q4"}},
    )
    assert r.status_code == 200, r.text
    s = r.json()["session"]
    assert s["placements"] == {"yellow glass cup": "Q2", "red ceramic bowl": "Q4"}
    types = [e["type"] for e in client.get(f"/v1/sessions/{sid}/events").json()]
    assert types[-3:] == ["corrected", "corrected", "proposed"]


def test_restart_replays_the_same_belief(db_url):
    with make_client(db_url) as c:
        sid = new_session(c)["session"]["id"]
        c.post(f"/v1/sessions/{sid}/messages", json={"text": "put it bottom left"})
        c.post(f"/v1/sessions/{sid}/messages", json={"text": "the colour and the type"})
        last = c.post(f"/v1/sessions/{sid}/messages", json={"text": "fine"}).json()["session"]
        events = c.get(f"/v1/sessions/{sid}/events").json()
    with make_client(db_url) as c:
        again = c.get(f"/v1/sessions/{sid}").json()
        assert again["belief"] == last["belief"]
        assert again["placements"] == last["placements"]
        assert c.get(f"/v1/sessions/{sid}/events").json() == events


def test_delete(client):
    sid = new_session(client)["session"]["id"]
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    assert client.get(f"/v1/sessions/{sid}").status_code == 404
    assert client.delete(f"/v1/sessions/{sid}").status_code == 404


def test_structured_turns_are_served_while_the_model_loads(db_url):
    """The database is ready, the model is not: /ready says which, structured turns go on
    (their questions worded by template), free text is 503 with Retry-After."""
    app = create_app(Settings(database_url=db_url), model_loader=lambda app, s: None)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        assert c.get("/health").json() == {"status": "ok"}
        r = c.get("/ready")
        expected = {"model": False, "database": True, "model_state": "loading"}
        assert r.status_code == 503 and r.json() == expected and r.headers["Retry-After"]
        assert c.get("/ready/database").status_code == 200
        assert c.get("/ready/model").status_code == 503
        created = c.post(
            "/v1/sessions", json={"domain": "dishwasher", "policy": {"name": "always"}}
        )
        session = created.json()["session"]
        sid, obj = session["id"], session["proposal"]["object"]
        r = c.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"})
        assert r.status_code == 503 and r.headers["Retry-After"]
        assert r.json()["code"] == "unavailable"
        r = c.post(f"/v1/sessions/{sid}/observations", json={"kind": "acceptance", "object": obj})
        assert r.status_code == 200, r.text
        asked = [e for e in c.get(f"/v1/sessions/{sid}/events").json() if e["type"] == "asked"]
        assert [e["payload"]["path"] for e in asked] == ["template"]


def test_ready_reports_a_model_that_failed_to_load(db_url):
    def fail(app, settings):  # type: ignore[no-untyped-def]
        app.state.load_error = "no weights"

    app = create_app(Settings(database_url=db_url), model_loader=fail)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        r = c.get("/ready")
        assert r.status_code == 503 and r.json()["model_state"] == "failed"
        assert c.get("/ready/database").status_code == 200
        assert c.get("/ready/nothing").status_code == 422


def test_openapi_documents_the_api(client):
    paths = client.get("/openapi.json").json()["paths"]
    for path in [
        "/v1/sessions",
        "/v1/sessions/{session_id}/messages",
        "/v1/sessions/{session_id}/observations",
        "/v1/sessions/{session_id}/answers",
        "/v1/sessions/{session_id}/proposal",
        "/v1/sessions/{session_id}/questions",
        "/v1/sessions/{session_id}/belief",
        "/v1/sessions/{session_id}/events",
        "/health",
        "/ready",
    ]:
        assert path in paths


def test_never_asks_what_the_person_just_showed(client):
    sid = new_session(client, policy={"name": "always"})["session"]["id"]
    for _ in range(6):
        s = client.get(f"/v1/sessions/{sid}").json()
        if s["pending_question"] is not None:
            client.post(
                f"/v1/sessions/{sid}/answers",
                json={"answer": "unsure"}
                if s["pending_question"]["kind"] != "feature"
                else {"features": []},
            )
            continue
        obj, loc = s["proposal"]["object"], s["proposal"]["location"]
        other = next(x["id"] for x in s["domain"]["locations"] if x["id"] != loc)
        client.post(
            f"/v1/sessions/{sid}/observations",
            json={"kind": "correction", "object": obj, "location": other},
        )
    events = client.get(f"/v1/sessions/{sid}/events").json()
    asked = [e for e in events if e["type"] == "asked"]
    assert asked
    for event in asked:
        before = next(
            e
            for e in reversed(events[: event["seq"] - 1])
            if e["type"] in ("corrected", "accepted")
        )
        q = event["payload"]["question"]
        assert q["kind"] != "location"
        assert not (q["kind"] == "state" and q["object"] == before["payload"]["object"])
