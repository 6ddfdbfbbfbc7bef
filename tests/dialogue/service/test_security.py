"""Access control, limits and idempotency of the service."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from dialogue.service.app import create_app
from dialogue.service.security import ConfigurationError, KeyRing, RateLimiter, hash_key
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language

KEYS = {"alice": "alice-secret-key", "bob": "bob-secret-key", "root": "root-secret-key"}


def settings(tmp_path, **extra):
    return Settings(database_url=f"sqlite:///{tmp_path / 'c.db'}", load_model=False, **extra)


@pytest.fixture
def keyed(tmp_path):
    config = settings(
        tmp_path,
        api_keys=f"alice={hash_key(KEYS['alice'])},bob={hash_key(KEYS['bob'])}",
        admin_keys=f"root={hash_key(KEYS['root'])}",
        host="0.0.0.0",
    )
    with TestClient(
        create_app(config, language=Language(None)), base_url="http://127.0.0.1"
    ) as client:
        yield client


def auth(name):
    return {"Authorization": f"Bearer {KEYS[name]}"}


def test_sessions_belong_to_their_key(keyed):
    r = keyed.post("/v1/sessions", json={"domain": "dishwasher"}, headers=auth("alice"))
    assert r.status_code == 201
    sid = r.json()["session"]["id"]
    assert keyed.get(f"/v1/sessions/{sid}", headers=auth("alice")).status_code == 200
    assert keyed.get(f"/v1/sessions/{sid}", headers=auth("bob")).status_code == 404
    r = keyed.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"}, headers=auth("bob"))
    assert r.status_code == 404
    assert keyed.delete(f"/v1/sessions/{sid}", headers=auth("bob")).status_code == 404
    assert [s["id"] for s in keyed.get("/v1/sessions", headers=auth("bob")).json()] == []
    assert keyed.get(f"/v1/sessions/{sid}", headers=auth("root")).status_code == 200
    assert sid in [s["id"] for s in keyed.get("/v1/sessions", headers=auth("root")).json()]
    r = keyed.post(
        f"/v1/sessions/{sid}/messages", json={"text": "looks good"}, headers=auth("root")
    )
    assert r.status_code == 200


@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"X-API-Key": "alice-secret-keyX"}]
)
def test_missing_or_wrong_key_is_401(keyed, headers):
    r = keyed.get("/v1/sessions", headers=headers)
    assert r.status_code == 401 and r.headers["WWW-Authenticate"] == "Bearer"
    assert keyed.get("/health").status_code == 200  # health stays open


def test_x_api_key_header_works(keyed):
    assert keyed.get("/v1/sessions", headers={"X-API-Key": KEYS["bob"]}).status_code == 200


def test_keys_are_configured_hashed():
    with pytest.raises(ConfigurationError, match="64 hex digits"):
        KeyRing([f"alice={KEYS['alice']}"])
    ring = KeyRing([f"alice={hash_key('k')}"])
    assert ring.authenticate("k") is not None and ring.authenticate("K") is None


def test_refuses_public_bind_without_keys(tmp_path):
    with pytest.raises(ConfigurationError, match="without API keys"):
        create_app(settings(tmp_path, host="0.0.0.0"))
    create_app(settings(tmp_path, host="127.0.0.1"))  # loopback: auth off is allowed


def test_rate_limit_answers_429_with_retry_after(tmp_path):
    config = settings(tmp_path, rate_limit_per_second=1.0, rate_limit_burst=3)
    with TestClient(
        create_app(config, language=Language(None)), base_url="http://127.0.0.1"
    ) as client:
        codes = [client.get("/v1/sessions").status_code for _ in range(5)]
        assert codes[:3] == [200, 200, 200] and codes[3:] == [429, 429]
        r = client.get("/v1/sessions")
        assert int(r.headers["Retry-After"]) >= 1
        assert client.get("/health").status_code == 200


def test_token_bucket_refills():
    limiter = RateLimiter(rate=2.0, burst=2)
    assert limiter.acquire("a", 0.0) == 0 and limiter.acquire("a", 0.0) == 0
    assert limiter.acquire("a", 0.0) == pytest.approx(0.5)
    assert limiter.acquire("a", 0.6) == 0
    assert limiter.acquire("b", 0.0) == 0


def test_body_and_text_limits(tmp_path):
    config = settings(tmp_path, max_body_bytes=4_000)
    with TestClient(
        create_app(config, language=Language(None)), base_url="http://127.0.0.1"
    ) as client:
        sid = client.post("/v1/sessions", json={"domain": "dishwasher"}).json()["session"]["id"]
        big = json.dumps({"text": "a" * 5_000})
        r = client.post(
            f"/v1/sessions/{sid}/messages",
            content=big,
            headers={"Content-Type": "application/json"},
        )
        assert r.status_code == 413
        r = client.post(f"/v1/sessions/{sid}/messages", json={"text": "a" * 2_500})
        assert r.status_code == 422  # within the body limit, over the text limit
        events = client.get(f"/v1/sessions/{sid}/events").json()
        assert [e["type"] for e in events] == ["created", "proposed"]  # nothing half-applied


def test_cors_allows_only_listed_origins(tmp_path):
    config = settings(tmp_path, cors_origins=["https://robot.example"])
    with TestClient(
        create_app(config, language=Language(None)), base_url="http://127.0.0.1"
    ) as client:
        ok = client.options(
            "/v1/sessions",
            headers={"Origin": "https://robot.example", "Access-Control-Request-Method": "POST"},
        )
        assert ok.headers.get("access-control-allow-origin") == "https://robot.example"
        bad = client.options(
            "/v1/sessions",
            headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"},
        )
        assert "access-control-allow-origin" not in bad.headers


class TestIdempotency:
    @pytest.fixture
    def client(self, tmp_path):
        with TestClient(
            create_app(settings(tmp_path), language=Language(None)), base_url="http://127.0.0.1"
        ) as c:
            yield c

    def test_same_key_same_body_replays(self, client):
        h = {"Idempotency-Key": "create-1"}
        first = client.post("/v1/sessions", json={"domain": "dishwasher"}, headers=h)
        again = client.post("/v1/sessions", json={"domain": "dishwasher"}, headers=h)
        assert first.status_code == again.status_code == 201
        assert again.json() == first.json() and again.headers["Idempotent-Replayed"] == "true"
        assert len(client.get("/v1/sessions").json()) == 1
        sid = first.json()["session"]["id"]
        h2 = {"Idempotency-Key": "msg-1"}
        a = client.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"}, headers=h2)
        b = client.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"}, headers=h2)
        assert a.json() == b.json()
        types = [e["type"] for e in client.get(f"/v1/sessions/{sid}/events").json()]
        assert types.count("accepted") == 1

    def test_same_key_other_body_is_422(self, client):
        h = {"Idempotency-Key": "k"}
        client.post("/v1/sessions", json={"domain": "dishwasher"}, headers=h)
        r = client.post("/v1/sessions", json={"domain": "pantry"}, headers=h)
        assert r.status_code == 422 and "different request body" in r.json()["detail"]

    def test_in_flight_is_409(self, client):
        client.app.state.in_flight_keys.add("-:busy")
        r = client.post(
            "/v1/sessions", json={"domain": "dishwasher"}, headers={"Idempotency-Key": "busy"}
        )
        assert r.status_code == 409

    def test_failed_requests_are_not_remembered(self, client):
        h = {"Idempotency-Key": "bad"}
        assert client.post("/v1/sessions", json={"domain": "nope"}, headers=h).status_code == 422
        assert client.post("/v1/sessions", json={"domain": "nope"}, headers=h).status_code == 422
