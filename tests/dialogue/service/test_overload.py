"""Past capacity the service sheds with 503 + Retry-After, keeps /health, and degrades phrasing.

A model whose calls block until released holds requests in flight deterministically, so these
tests do not depend on the machine's speed.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import httpx

import inference as inf
from dialogue.service.app import create_app
from dialogue.service.settings import Settings
from dialogue.sessions.language import Language
from tests.held_model import HeldModel

UNDECIDED = (
    "the thing my aunt mentioned last week"  # grounding cannot decide it: the model is asked
)


def _app(tmp_path: Any, model: HeldModel, **extra: Any) -> Any:
    config = Settings(database_url=f"sqlite:///{tmp_path / 'o.db'}", load_model=False, **extra)
    return create_app(config, language=Language(model, phrase_with_model=False))


async def _with_client(app: Any, body: Any) -> Any:
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
            return await body(client)


async def _new_session(client: httpx.AsyncClient) -> str:
    body = {"domain": "dishwasher", "policy": {"name": "never"}}
    r = await client.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    return str(r.json()["session"]["id"])


async def _until(event: threading.Event) -> None:
    for _ in range(3000):
        if event.is_set():
            return
        await asyncio.sleep(0.01)
    raise TimeoutError("the held request never reached the model")


def test_free_text_past_the_queue_is_503_while_structured_turns_go_on(tmp_path):
    model = HeldModel()

    async def body(client: httpx.AsyncClient) -> None:
        held, other, robot = [await _new_session(client) for _ in range(3)]
        first = asyncio.create_task(
            client.post(f"/v1/sessions/{held}/messages", json={"text": UNDECIDED})
        )
        await _until(model.entered)
        r = await client.post(f"/v1/sessions/{other}/messages", json={"text": "yes"})
        assert r.status_code == 503
        assert int(r.headers["Retry-After"]) >= 1
        assert "busy" in r.json()["detail"]
        # A text answer to a question is free text too; a structured turn is not held up.
        proposal = (await client.get(f"/v1/sessions/{robot}/proposal")).json()
        r = await client.post(
            f"/v1/sessions/{robot}/observations",
            json={"kind": "acceptance", "object": proposal["object"]},
        )
        assert r.status_code == 200
        model.release.set()
        assert (await first).status_code == 200
        # Shed means nothing was written: the session takes the same message once there is room.
        events = (await client.get(f"/v1/sessions/{other}/events")).json()
        assert [e["type"] for e in events] == ["created", "proposed"]
        r = await client.post(f"/v1/sessions/{other}/messages", json={"text": "yes"})
        assert r.status_code == 200

    asyncio.run(_with_client(_app(tmp_path, model, text_queue=1), body))


def test_past_max_in_flight_is_503_with_retry_after_and_health_answers(tmp_path):
    model = HeldModel()

    async def body(client: httpx.AsyncClient) -> None:
        sid = await _new_session(client)
        first = asyncio.create_task(
            client.post(f"/v1/sessions/{sid}/messages", json={"text": UNDECIDED})
        )
        await _until(model.entered)
        r = await client.get("/v1/domains")
        assert r.status_code == 503
        assert r.headers["Retry-After"] == "1"
        health = await client.get("/health")
        assert health.status_code == 200 and health.json() == {"status": "ok"}
        model.release.set()
        assert (await first).status_code == 200
        assert (await client.get("/v1/domains")).status_code == 200

    asyncio.run(_with_client(_app(tmp_path, model, max_in_flight=1), body))


def test_a_question_waits_for_a_busy_model_only_so_long_then_uses_the_template():
    model = HeldModel()
    language = Language(model, phrase_wait_s=0.05)
    domain = inf.load_domain("dishwasher")
    question = inf.FeatureQuestion(domain.objects[0].name, tuple(f.name for f in domain.features))
    worker = threading.Thread(target=language.phrase, args=(question, domain, 0))
    worker.start()
    try:
        assert model.entered.wait(timeout=10)
        busy = language.phrase(question, domain, 1)
    finally:
        model.release.set()
        worker.join(timeout=30)
    assert busy.path == "template"
    assert "busy" in busy.reason
    assert busy.text == busy.template
    # With the model free again it is asked (and its answer judged) as before.
    model.entered.clear()
    language.phrase(question, domain, 2)
    assert model.entered.is_set()
