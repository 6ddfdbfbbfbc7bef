"""The real server under kill -9 and concurrent writers: nothing acknowledged is lost."""

from __future__ import annotations

import asyncio
import random
import sqlite3
import threading
import uuid

import httpx
import pytest

from evals.load_test import many_objects_domain
from tests.server_process import ServerProcess

pytestmark = pytest.mark.slow


def bars(session: dict) -> list:
    return session["belief"]["bars"]


def next_request(session: dict, rng: random.Random) -> tuple[str, dict]:
    sid = session["id"]
    if session["pending_question"] is not None:
        q = session["pending_question"]
        if q["kind"] == "feature":
            feats = [f for f in q["options"]["features"] if rng.random() < 0.5]
            return f"/v1/sessions/{sid}/answers", {"features": feats}
        if q["kind"] == "location":
            return f"/v1/sessions/{sid}/answers", {
                "location": rng.choice(list(q["options"]["locations"]))
            }
        return f"/v1/sessions/{sid}/answers", {"answer": rng.choice(["yes", "no"])}
    proposal = session["proposal"]
    if rng.random() < 0.5:
        return f"/v1/sessions/{sid}/observations", {
            "kind": "acceptance",
            "object": proposal["object"],
        }
    others = [
        loc["id"] for loc in session["domain"]["locations"] if loc["id"] != proposal["location"]
    ]
    return f"/v1/sessions/{sid}/observations", {
        "kind": "correction",
        "object": proposal["object"],
        "location": rng.choice(others),
    }


NO_RATE_LIMIT = {"CLARIFY_RATE_LIMIT_PER_SECOND": "1000000", "CLARIFY_RATE_LIMIT_BURST": "1000000"}


def test_kill_9_loses_nothing_acknowledged(tmp_path):
    db = tmp_path / "faults.db"
    server = ServerProcess(db, env=NO_RATE_LIMIT)
    server.start()
    rng = random.Random(1234)
    client = httpx.Client(base_url=server.url, timeout=60.0)

    def new_session() -> dict:
        r = client.post(
            "/v1/sessions", json={"domain": many_objects_domain(180), "policy": {"name": "always"}}
        )
        assert r.status_code == 201, r.text
        return r.json()["session"]

    session = new_session()
    acked = session["event_count"]
    kills = 0
    try:
        while kills < 5:
            killer = threading.Timer(rng.uniform(0.1, 0.6), server.kill)
            killer.start()
            pending: tuple[str, dict, str] | None = None
            while True:
                if session["done"]:
                    try:
                        fresh = new_session()  # keep going until the fifth kill
                    except httpx.HTTPError:
                        pending = None  # killed while creating: the old session is checked
                        break
                    session, acked = fresh, fresh["event_count"]
                path, body = next_request(session, rng)
                key = uuid.uuid4().hex
                pending = (path, body, key)
                try:
                    r = client.post(path, json=body, headers={"Idempotency-Key": key})
                except httpx.HTTPError:
                    break  # killed mid-request: not acknowledged
                assert r.status_code == 200, r.text
                session = r.json()["session"]
                acked = session["event_count"]
                pending = None
            killer.cancel()
            server.kill()
            kills += 1
            assert sqlite3.connect(db).execute("PRAGMA integrity_check").fetchone()[0] == "ok"
            server.start()
            sid = session["id"]
            events = client.get(f"/v1/sessions/{sid}/events").json()
            seqs = [e["seq"] for e in events]
            assert seqs == list(range(1, len(seqs) + 1)), "gap or duplicate in the log"
            assert len(seqs) >= acked, "an acknowledged event was lost"
            replayed = client.get(f"/v1/sessions/{sid}").json()
            if pending is not None:
                # The same request again, with the same key: applied once, whether or not the
                # killed attempt had committed.
                path, body, key = pending
                r = client.post(path, json=body, headers={"Idempotency-Key": key})
                assert r.status_code == 200, r.text
                again = client.get(f"/v1/sessions/{sid}/events").json()
                assert len(again) >= len(events)
                assert r.json()["session"]["event_count"] == len(again)
                session = r.json()["session"]
                assert bars(client.get(f"/v1/sessions/{sid}").json()) == bars(session)
            else:
                assert len(seqs) == acked
                assert bars(replayed) == bars(session)
                session = replayed
            acked = session["event_count"]
    finally:
        client.close()
        server.stop()
    assert kills == 5


def test_concurrent_messages_keep_order(tmp_path):
    server = ServerProcess(tmp_path / "order.db", env=NO_RATE_LIMIT)
    server.start()
    try:
        with httpx.Client(base_url=server.url) as c:
            sid = c.post(
                "/v1/sessions",
                json={"domain": many_objects_domain(60), "policy": {"name": "never"}},
            ).json()["session"]["id"]

        async def fire() -> list[httpx.Response]:
            async with httpx.AsyncClient(base_url=server.url, timeout=60.0) as ac:
                return await asyncio.gather(
                    *(
                        ac.post(f"/v1/sessions/{sid}/messages", json={"text": "looks good"})
                        for _ in range(50)
                    )
                )

        responses = asyncio.run(fire())
        assert all(r.status_code == 200 for r in responses)
        counts = sorted(r.json()["session"]["event_count"] for r in responses)
        assert len(set(counts)) == 50, "two messages saw the same state"
        with httpx.Client(base_url=server.url) as c:
            events = c.get(f"/v1/sessions/{sid}/events").json()
            final = c.get(f"/v1/sessions/{sid}").json()
        assert [e["seq"] for e in events] == list(range(1, len(events) + 1))
        assert sum(e["type"] == "accepted" for e in events) == 50
        assert len(final["placements"]) == 50
    finally:
        server.stop()
