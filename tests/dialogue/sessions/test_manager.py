"""The session manager: per-session state only for sessions that exist, a cache bounded by
count and by belief size."""

from __future__ import annotations

import asyncio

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
