"""Several real `clarify serve` processes on one throwaway PostgreSQL (tests/postgres.py), as a
deployment behind a proxy would run them: any process serves any request for any session.

- a sequential client round-robined over three processes: every request succeeds;
- 50 concurrent writes to one session from three processes: each succeeds or gets the
  documented 409 sequence_conflict; the log is gap-free; every process shows the same belief;
- a DELETE on one process is seen by the others at once, for reads and writes;
- the same Idempotency-Key sent to two processes at once is applied once: the loser gets the
  replay or a 409, never a 503;
- kill -9 of one of two processes under load loses nothing acknowledged, and the other serves
  those sessions;
- the rate limit holds for the deployment, not per process.
"""

from __future__ import annotations

import asyncio
import random
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests import postgres as pg
from tests.dialogue.service.test_faults import next_request
from tests.server_process import ServerProcess

pytestmark = pytest.mark.slow

NO_RATE_LIMIT = {"CLARIFY_RATE_LIMIT_PER_SECOND": "1000000", "CLARIFY_RATE_LIMIT_BURST": "1000000"}


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    try:
        with pg.cluster() as template:
            yield template
    except pg.Unavailable as exc:
        pytest.skip(str(exc))


def start_servers(
    template: str, logs: Path, n: int, env: dict[str, str] | None = None
) -> list[ServerProcess]:
    """`n` servers on one fresh database, started side by side."""
    url = pg.new_database(template)
    servers = [
        ServerProcess(url, env=env or NO_RATE_LIMIT, log=logs / f"server{i}.log") for i in range(n)
    ]
    failures: list[BaseException] = []

    def start(server: ServerProcess) -> None:
        try:
            server.start(timeout=120)
        except BaseException as exc:  # reported below
            failures.append(exc)

    threads = [threading.Thread(target=start, args=(s,)) for s in servers]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failures:
        for s in servers:
            s.stop()
        raise failures[0]
    return servers


@pytest.fixture(scope="module")
def trio(cluster: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[str]]:
    servers = start_servers(cluster, tmp_path_factory.mktemp("trio"), 3)
    try:
        yield [s.url for s in servers]
    finally:
        for s in servers:
            s.stop()


def clean(r: httpx.Response) -> None:
    """An error body is a short message and a code: no SQL, no driver text, no key."""
    if r.status_code >= 400:
        body = r.json()
        assert set(body) <= {"detail", "code", "request_id"} and body["code"], r.text
        for leak in ("INSERT", "SELECT", "UPDATE", "psycopg", "sqlalchemy", "-:"):
            assert leak not in body["detail"], r.text
        assert len(body["detail"]) < 200


def create(url: str, policy: str = "always", **kwargs: Any) -> dict[str, Any]:
    body = {"domain": "dishwasher", "policy": {"name": policy}}
    r = httpx.post(f"{url}/v1/sessions", json=body, timeout=30, **kwargs)
    assert r.status_code == 201, r.text
    return dict(r.json()["session"])


def events(url: str, sid: str) -> list[dict[str, Any]]:
    r = httpx.get(f"{url}/v1/sessions/{sid}/events", timeout=30)
    assert r.status_code == 200, r.text
    return list(r.json())


def metric(urls: list[str], name: str) -> float:
    """A counter summed over every process's /metrics."""
    total = 0.0
    for url in urls:
        for line in httpx.get(f"{url}/metrics", timeout=10).text.splitlines():
            if line.startswith(name + " ") or line.startswith(name + "{"):
                total += float(line.rsplit(" ", 1)[1])
    return total


def test_a_sequential_client_round_robined_over_processes_always_succeeds(trio):
    """What broke before: the second process's cached copy was stale, so one client sending
    requests one at a time got 422s (on some requests, for ever)."""
    a, b, c = trio
    # the case from the issue: create on A, accept through B, accept the next through A
    session = create(a, policy="never")
    sid = session["id"]
    for url in (b, a, c, a):
        obj = session["proposal"]["object"]
        r = httpx.post(
            f"{url}/v1/sessions/{sid}/observations",
            json={"kind": "acceptance", "object": obj},
            timeout=30,
        )
        assert r.status_code == 200, r.text
        session = r.json()["session"]
    # a whole session, with questions, one request at a time, each to the next process
    session = create(a)
    sid = session["id"]
    rng = random.Random(7)
    served = 0
    while not session["done"]:
        path, body = next_request(session, rng)
        url = trio[served % 3]
        r = httpx.post(url + path, json=body, timeout=30)
        assert r.status_code == 200, (served, url, r.text)
        session = r.json()["session"]
        served += 1
        # every other process shows exactly this state at once
        for other in trio:
            seen = httpx.get(f"{other}/v1/sessions/{sid}", timeout=30).json()
            assert seen["event_count"] == session["event_count"]
            assert seen["belief"] == session["belief"]
    assert served >= 8
    assert [e["seq"] for e in events(c, sid)] == list(range(1, session["event_count"] + 1))


def test_fifty_concurrent_writes_to_one_session_across_processes(trio):
    session = create(trio[0], policy="never")
    sid, obj = session["id"], session["proposal"]["object"]
    r = httpx.post(
        f"{trio[0]}/v1/sessions/{sid}/observations",
        json={"kind": "acceptance", "object": obj},
        timeout=30,
    )
    assert r.status_code == 200
    before = r.json()["session"]["event_count"]
    retries_before = metric(trio, "clarify_sequence_conflict_retries_total")
    # Corrections of an object placed before are valid in any state: every write can succeed.
    bodies = [
        {"kind": "correction", "object": obj, "location": ["Q1", "Q2", "Q3"][i % 3]}
        for i in range(50)
    ]

    async def send_all() -> list[httpx.Response]:
        clients = [httpx.AsyncClient(base_url=url, timeout=60) for url in trio]
        try:
            return await asyncio.gather(
                *(
                    clients[i % 3].post(f"/v1/sessions/{sid}/observations", json=body)
                    for i, body in enumerate(bodies)
                )
            )
        finally:
            for client in clients:
                await client.aclose()

    answers = asyncio.run(send_all())
    ok = [r for r in answers if r.status_code == 200]
    for r in answers:
        clean(r)
        assert r.status_code in (200, 409), r.text
        if r.status_code == 409:
            assert r.json()["code"] == "sequence_conflict" and r.headers["Retry-After"] == "1"
    log = events(trio[1], sid)
    assert [e["seq"] for e in log] == list(range(1, len(log) + 1))
    feedback = [e for e in log[before:] if e["type"] in ("accepted", "corrected")]
    assert len(feedback) == len(ok) >= 40
    beliefs = [httpx.get(f"{url}/v1/sessions/{sid}/belief", timeout=30).json() for url in trio]
    assert beliefs[0] == beliefs[1] == beliefs[2]
    # the race was real: processes lost writes to each other and computed them again
    assert metric(trio, "clarify_sequence_conflict_retries_total") > retries_before


def test_a_delete_on_one_process_is_seen_by_the_others_at_once(trio):
    a, b, c = trio
    session = create(a, policy="never")
    sid, obj = session["id"], session["proposal"]["object"]
    for url in trio:  # every process has it cached
        assert httpx.get(f"{url}/v1/sessions/{sid}", timeout=30).status_code == 200
    assert httpx.delete(f"{b}/v1/sessions/{sid}", timeout=30).status_code == 204
    body = {"kind": "acceptance", "object": obj}
    for url in (a, c):
        assert httpx.get(f"{url}/v1/sessions/{sid}", timeout=30).status_code == 404
        assert httpx.get(f"{url}/v1/sessions/{sid}/belief", timeout=30).status_code == 404
        r = httpx.post(f"{url}/v1/sessions/{sid}/observations", json=body, timeout=30)
        assert r.status_code == 404 and r.json()["code"] == "not_found"
        assert sid not in {s["id"] for s in httpx.get(f"{url}/v1/sessions", timeout=30).json()}
    assert httpx.delete(f"{c}/v1/sessions/{sid}", timeout=30).status_code == 404


def _race(requests: list[tuple[str, str, dict[str, Any], str]]) -> list[httpx.Response]:
    """(url, path, body, key) requests sent at the same moment."""

    async def send() -> list[httpx.Response]:
        async with httpx.AsyncClient(timeout=60) as client:
            return await asyncio.gather(
                *(
                    client.post(url + path, json=body, headers={"Idempotency-Key": key})
                    for url, path, body, key in requests
                )
            )

    return asyncio.run(send())


def test_the_same_idempotency_key_on_two_processes_is_applied_once(trio):
    a, b, _ = trio
    body = {"domain": "dishwasher", "policy": {"name": "never"}}
    known = {s["id"] for s in httpx.get(f"{a}/v1/sessions?limit=1000", timeout=30).json()}
    created: set[str] = set()
    statuses: list[int] = []
    for i in range(10):
        key = f"create-{i}-{random.random()}"
        answers = _race([(a, "/v1/sessions", body, key), (b, "/v1/sessions", body, key)])
        for r in answers:
            clean(r)
            statuses.append(r.status_code)
            assert r.status_code in (201, 409), r.text
            if r.status_code == 201:
                created.add(r.json()["session"]["id"])
        assert len({r.json()["session"]["id"] for r in answers if r.status_code == 201}) == 1
    listed = {s["id"] for s in httpx.get(f"{a}/v1/sessions?limit=1000", timeout=30).json()}
    assert listed - known == created and len(created) == 10
    # and a turn: applied once, the same answer from both (or a 409)
    session = create(a, policy="never")
    sid, obj = session["id"], session["proposal"]["object"]
    turn = {"kind": "acceptance", "object": obj}
    path = f"/v1/sessions/{sid}/observations"
    answers = _race([(a, path, turn, "turn-key"), (b, path, turn, "turn-key")])
    for r in answers:
        clean(r)
        assert r.status_code in (200, 409), r.text
    ok = [r.json() for r in answers if r.status_code == 200]
    assert ok and all(x == ok[0] for x in ok)
    assert [e["type"] for e in events(b, sid)].count("accepted") == 1
    # and a delete: both 204 (one of them the replay), or a 409, never a 404 or a 503
    for i in range(5):
        sid = create(a, policy="never")["id"]
        key = f"delete-{i}-{random.random()}"

        async def delete_twice(sid: str = sid, key: str = key) -> list[httpx.Response]:
            async with httpx.AsyncClient(timeout=60) as client:
                return await asyncio.gather(
                    *(
                        client.delete(f"{url}/v1/sessions/{sid}", headers={"Idempotency-Key": key})
                        for url in (a, b)
                    )
                )

        answers = asyncio.run(delete_twice())
        for r in answers:
            clean(r)
            statuses.append(r.status_code)
        assert sorted(r.status_code for r in answers) in ([204, 204], [204, 409]), answers
    assert 503 not in statuses


def test_kill_9_of_one_process_under_load_loses_nothing_acknowledged(cluster, tmp_path):
    a, b = start_servers(cluster, tmp_path, 2)
    try:
        sessions = [create(random.choice([a.url, b.url]), policy="always") for _ in range(6)]
        acked: dict[str, int] = {s["id"]: s["event_count"] for s in sessions}
        stop = time.monotonic() + 4.0
        killed = threading.Event()
        errors: list[str] = []

        def client(session: dict[str, Any], seed: int) -> None:
            rng = random.Random(seed)
            with httpx.Client(timeout=30) as http:
                turn = 0
                while time.monotonic() < stop and not session["done"]:
                    url = b.url if killed.is_set() or turn % 2 else a.url
                    turn += 1
                    path, body = next_request(session, rng)
                    try:
                        r = http.post(url + path, json=body)
                    except httpx.HTTPError:
                        if url != a.url:
                            errors.append(f"{url}: connection failed")
                        session = http.get(f"{b.url}/v1/sessions/{session['id']}").json()
                        continue
                    if r.status_code != 200:
                        errors.append(r.text)
                        return
                    session = r.json()["session"]
                    acked[session["id"]] = max(acked[session["id"]], session["event_count"])

        threads = [threading.Thread(target=client, args=(s, i)) for i, s in enumerate(sessions)]
        for t in threads:
            t.start()
        time.sleep(1.5)
        a.kill()
        killed.set()
        for t in threads:
            t.join(timeout=60)
        assert errors == []
        for sid, count in acked.items():
            log = events(b.url, sid)
            assert [e["seq"] for e in log] == list(range(1, len(log) + 1))
            assert len(log) >= count
            r = httpx.get(f"{b.url}/v1/sessions/{sid}/belief", timeout=30)
            assert r.status_code == 200
        assert sum(acked.values()) > sum(s["event_count"] for s in sessions) + 10
    finally:
        a.stop()
        b.stop()


def test_the_rate_limit_holds_for_the_deployment(cluster, tmp_path):
    env = {"CLARIFY_RATE_LIMIT_PER_SECOND": "5", "CLARIFY_RATE_LIMIT_BURST": "10"}
    servers = start_servers(cluster, tmp_path, 2, env=env)
    try:
        started = time.monotonic()
        answers: list[httpx.Response] = []
        with httpx.Client(timeout=30) as http:
            for i in range(60):
                answers.append(http.get(f"{servers[i % 2].url}/v1/sessions"))
        elapsed = time.monotonic() - started
        allowed = sum(r.status_code == 200 for r in answers)
        refused = [r for r in answers if r.status_code == 429]
        assert allowed + len(refused) == 60
        # one bucket for the deployment: a burst of 10 and 5/s, not twice that
        assert 10 <= allowed <= 10 + 5 * elapsed + 1, (allowed, elapsed)
        assert all(r.headers["Retry-After"] and r.json()["code"] == "rate_limited" for r in refused)
        assert {i % 2 for i, r in enumerate(answers) if r.status_code == 429} == {0, 1}
    finally:
        for s in servers:
            s.stop()
