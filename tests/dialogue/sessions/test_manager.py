"""The session manager: per-session state only for sessions that exist, a cache bounded by
count and by belief size."""

from __future__ import annotations

import asyncio
from typing import Any

import inference as inf
from dialogue.sessions.manager import SessionManager, belief_cells
from dialogue.sessions.session import SessionSettings
from dialogue.store.sql import EventStore


def test_the_cache_is_bounded_by_belief_size(tmp_path):
    store = EventStore(f"sqlite:///{tmp_path / 'm.db'}")
    domain = inf.load_domain("dishwasher")  # 6 trees x 8 objects = 48 cells
    manager = SessionManager(store, lambda turn: "{}", cache_size=100, cache_cells=100)

    async def create() -> None:
        for _ in range(4):
            await manager.create(None, domain, SessionSettings(), None)

    asyncio.run(create())
    cached = [s for s, _ in manager._cache.values()]
    assert len(cached) == 2 and sum(belief_cells(s) for s in cached) == 96
    assert set(manager._cells) == set(manager._cache)
    store.close()


def _first_question(
    tmp_path, *, others_waiting: int = 0, prepare_readings: bool = True
) -> tuple[SessionManager, Any, list[Any]]:
    """A manager whose model Language is a fake, after a correction that asks a question:
    (manager, the fake, the model's `prepare` calls)."""
    from dialogue.model.fake import FakeLanguageModel, PrepareCall
    from dialogue.sessions import turns
    from dialogue.sessions.language import Language

    tmp_path.mkdir(parents=True, exist_ok=True)
    store = EventStore(f"sqlite:///{tmp_path / 'q.db'}")
    manager = SessionManager(store, lambda turn: "{}")
    model = FakeLanguageModel()
    manager.language = Language(model, phrase_with_model=False, prepare_readings=prepare_readings)
    domain = inf.load_domain("dishwasher")

    async def correct_the_first_proposal() -> None:
        await manager.create(None, domain, SessionSettings(policy="always"), None)
        (session_id,) = manager._cache
        session = await manager.get(session_id, None)
        assert session.proposal is not None
        obj, proposed = session.proposal
        elsewhere = next(loc.id for loc in domain.locations if loc.id != proposed)
        manager._text_depth = others_waiting
        await manager.run(
            session_id, None, lambda s, lang: turns.observe(s, "correction", obj, elsewhere, lang)
        )

    asyncio.run(correct_the_first_proposal())
    manager.language._pool.shutdown(wait=True)
    store.close()
    return manager, model, [c for c in model.calls if isinstance(c, PrepareCall)]


def test_no_reading_is_prepared_while_other_messages_wait_or_when_turned_off(tmp_path):
    _, model, prepared = _first_question(tmp_path / "busy", others_waiting=2)
    assert prepared == [] and model.calls == []
    _, model, prepared = _first_question(tmp_path / "off", prepare_readings=False)
    assert prepared == [] and model.calls == []


def test_a_turn_that_asks_a_question_starts_the_model_on_its_reading(tmp_path):
    """The model prepares the pending question's reading as the turn is stored, with the very
    text the person's answer will be read after."""
    from dialogue.model.fake import PrepareCall
    from dialogue.parsing._items import item_context, item_prefix, item_prompt
    from dialogue.sessions.acts import pending_reading

    manager, _, prepared = _first_question(tmp_path)
    (session,) = [s for s, _ in manager._cache.values()]
    assert session.pending is not None
    asked, context = pending_reading(session.domain, session.pending)
    assert prepared == [PrepareCall(item_prefix(), item_context(asked, context))]
    assert item_prompt("the colour", asked, context).startswith(prepared[0].text)
