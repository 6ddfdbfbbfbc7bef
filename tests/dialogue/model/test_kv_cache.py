"""The bounded LRU the model keeps its keys and values in."""

from __future__ import annotations

import pytest

from dialogue.model._kv_cache import Lru


def test_reading_makes_an_entry_the_most_recent_and_the_least_recent_goes_first():
    lru: Lru[str, int] = Lru(2)
    lru.put("a", 1)
    lru.put("b", 2)
    assert lru.get("a") == 1  # now b is the least recent
    lru.put("c", 3)
    assert lru.keys() == ["a", "c"] and lru.get("b") is None and len(lru) == 2
    assert list(lru.items()) == [("a", 1), ("c", 3)]  # reading them moved nothing
    assert lru.keys() == ["a", "c"]
    lru.put("a", 4)  # put again: replaced, and the most recent
    assert lru.keys() == ["c", "a"] and lru.get("a") == 4
    lru.clear()
    assert len(lru) == 0


def test_a_bound_below_one_is_refused_by_value():
    with pytest.raises(ValueError, match="at least 1 entry, not 0"):
        Lru(0)
