"""Errors are mapped to HTTP at one boundary; a bug in our code is a logged 500, not a 422."""

from __future__ import annotations

import logging

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from dialogue.service.app import create_app
from dialogue.service.errors import ERROR_MAP
from dialogue.service.schemas import AnswerIn
from dialogue.service.settings import Settings
from dialogue.sessions import session as session_module
from dialogue.sessions import turns
from dialogue.sessions.language import Language


@pytest.fixture
def client(tmp_path):
    config = Settings(database_url=f"sqlite:///{tmp_path / 'e.db'}", load_model=False)
    with TestClient(create_app(config, language=Language(None)), base_url="http://127.0.0.1") as c:
        yield c


def _session(client) -> str:
    r = client.post("/v1/sessions", json={"domain": "dishwasher", "policy": {"name": "never"}})
    assert r.status_code == 201, r.text
    return str(r.json()["session"]["id"])


def test_a_value_error_from_our_code_is_a_logged_500_with_a_request_id(client, monkeypatch, caplog):
    sid = _session(client)

    def broken(*args, **kwargs):
        raise ValueError("an injected bug")

    monkeypatch.setattr(turns, "observe", broken)
    with caplog.at_level(logging.ERROR, logger="clarify.service"):
        r = client.post(
            f"/v1/sessions/{sid}/observations",
            json={"kind": "acceptance", "object": "yellow glass cup"},
        )
    assert r.status_code == 500
    body = r.json()
    assert body["code"] == "internal"
    assert body["request_id"] == r.headers["X-Request-ID"]
    assert "injected" not in r.text  # the bug's text stays in the log
    logged = [rec for rec in caplog.records if body["request_id"] in rec.getMessage()]
    assert logged and logged[0].exc_info is not None
    # Nothing was half applied, and the session still works once the bug is gone.
    monkeypatch.undo()
    events = client.get(f"/v1/sessions/{sid}/events").json()
    assert [e["type"] for e in events] == ["created", "proposed"]


def test_every_response_carries_a_distinct_request_id(client):
    a = client.get("/health")
    b = client.get("/v1/sessions/nope")
    assert a.headers["X-Request-ID"] != b.headers["X-Request-ID"]
    assert len(a.headers["X-Request-ID"]) == 32
    assert b.status_code == 404 and b.json()["code"] == "not_found"


def test_a_log_that_does_not_replay_is_a_500_not_the_clients_fault(client, monkeypatch):
    sid = _session(client)
    client.app.state.manager._cache.clear()  # the next request replays the stored log

    def corrupt(*args, **kwargs):
        raise session_module.CorruptLogError("replaying event 2 gave a different belief")

    monkeypatch.setattr(session_module.Session, "replay", corrupt)
    r = client.get(f"/v1/sessions/{sid}")
    assert r.status_code == 500 and r.json()["request_id"] == r.headers["X-Request-ID"]


def test_session_errors_carry_no_http_status():
    for exc_type in (
        session_module.SessionError,
        session_module.NotFoundError,
        session_module.ConflictError,
        session_module.UnavailableError,
    ):
        assert not hasattr(exc_type("x"), "status")
    mapped = {t: status for t, status, _, _ in ERROR_MAP}
    assert mapped[session_module.NotFoundError] == 404
    assert mapped[session_module.ConflictError] == 409
    assert mapped[session_module.SessionError] == 422
    assert ValueError not in mapped and Exception not in mapped
    # a subclass is listed before its base, so the first match is the most specific
    types = [t for t, *_ in ERROR_MAP]
    for i, t in enumerate(types):
        assert not any(issubclass(t, earlier) for earlier in types[:i]), t


@pytest.mark.parametrize(
    "body",
    [{"features": ["colour"]}, {"answer": "yes"}, {"location": "Q1"}, {"text": "the colour"}],
)
def test_answer_in_accepts_exactly_one(body):
    assert AnswerIn(**body).model_dump(exclude_none=True) == body


@pytest.mark.parametrize(
    "body",
    [{}, {"answer": "yes", "text": "yes"}, {"features": [], "location": "Q1"}],
)
def test_answer_in_refuses_none_or_several(body):
    with pytest.raises(ValidationError, match="exactly one of features, answer, location or text"):
        AnswerIn(**body)


def test_answer_with_two_fields_is_a_422_naming_the_rule(client):
    sid = _session(client)
    r = client.post(f"/v1/sessions/{sid}/answers", json={"answer": "yes", "location": "Q1"})
    assert r.status_code == 422 and "exactly one of" in r.json()["detail"]


# ---------------------------------------------------------------- bodies that say what to fix

JSON = {"Content-Type": "application/json"}


@pytest.mark.parametrize(
    ("body", "headers", "detail"),
    [
        (
            b'{"domain": "dishwasher",,}',
            JSON,
            "request body is not valid JSON (line 1, column 25): "
            "expecting property name enclosed in double quotes",
        ),
        (
            b'{"domain":\n  "dishwasher"\n  "policy": {}}',
            JSON,
            "request body is not valid JSON (line 3, column 3): expecting ',' delimiter",
        ),
        (
            b'{"domain": "dishwasher"}',
            {},
            "send Content-Type: application/json (the request had none)",
        ),
        (
            b'{"domain": "dishwasher"}',
            {"Content-Type": "application/x-www-form-urlencoded"},
            "send Content-Type: application/json (it was application/x-www-form-urlencoded)",
        ),
        (b'["dishwasher"]', JSON, "request body must be a JSON object, got an array"),
        (b'"dishwasher"', JSON, "request body must be a JSON object, got a string"),
        (b"", JSON, "request body is empty: send a JSON object"),
    ],
    ids=["json", "json-lines", "no-type", "form-type", "array", "string", "empty"],
)
def test_a_body_that_cannot_be_read_says_what_to_fix(client, body, headers, detail):
    r = client.post("/v1/sessions", content=body, headers=headers)
    assert r.status_code == 422
    assert r.json() == {"detail": detail, "code": "invalid_request"}


def test_a_message_without_content_type_says_so(client):
    sid = _session(client)
    r = client.post(f"/v1/sessions/{sid}/messages", content=b'{"text": "looks good"}')
    assert r.status_code == 422
    assert r.json()["detail"] == "send Content-Type: application/json (the request had none)"
    assert len(client.get(f"/v1/sessions/{sid}/events").json()) == 2  # nothing was applied


def test_field_errors_still_name_the_field(client):
    r = client.post("/v1/sessions", json={"domian": "dishwasher"})
    assert r.status_code == 422
    assert r.json()["detail"] == "domain: Field required; domian: Extra inputs are not permitted"
