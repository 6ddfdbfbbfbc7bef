"""Per-domain lookup tables shared by the question code: names to objects, scenes as arrays.

A session asks about the same scene turn after turn, so which scene objects a condition covers
is answered from boolean columns built once per (domain, scene) instead of a Python loop over
every object per condition.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any, Generic, TypeVar

import numpy as np
import numpy.typing as npt

from .domain import Domain, DomainObject

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
_MAX_DOMAINS = 64
_MAX_ENTRIES = 4096
K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class SceneIndex:
    """Scene objects as arrays: their names, domain rows and one boolean column per value."""

    def __init__(self, domain: Domain, rows: IntArray) -> None:
        self.rows = rows
        objects = [domain.objects[i] for i in rows]
        self.names = np.asarray([o.name for o in objects], dtype=object)
        self.columns: dict[tuple[str, str], BoolArray] = {}
        for f, feature in enumerate(domain.features):
            values = np.asarray([o.features[f][1] for o in objects], dtype=object)
            for value in feature.values:
                self.columns[(feature.name, value)] = values == value

    def covers(self, condition: tuple[tuple[str, str], ...]) -> tuple[str, ...]:
        hit = np.ones(len(self.rows), dtype=bool)
        for pair in condition:
            hit &= self.columns[pair]
        return tuple(self.names[hit].tolist())


class BoundedCache(Generic[K, V]):
    """A dict that forgets everything when full (entries are cheap to rebuild)."""

    def __init__(self, size: int = _MAX_ENTRIES) -> None:
        self._size = size
        self._items: dict[K, V] = {}

    def get(self, key: K) -> V | None:
        return self._items.get(key)

    def put(self, key: K, value: V) -> V:
        if len(self._items) >= self._size:
            self._items.clear()
        self._items[key] = value
        return value


class DomainIndex:
    def __init__(self, domain: Domain) -> None:
        self.domain = domain
        self.row_of = {o.name: i for i, o in enumerate(domain.objects)}
        self._scenes: dict[tuple[str, ...], SceneIndex] = {}
        self._groups: dict[tuple[str, ...], IntArray] = {}
        self._by_identity: dict[int, tuple[tuple[str, ...], IntArray]] = {}
        self.candidates: BoundedCache[Hashable, tuple[Any, ...]] = BoundedCache(256)

    def object(self, name: str) -> DomainObject | None:
        row = self.row_of.get(name)
        return None if row is None else self.domain.objects[row]

    def scene(self, names: tuple[str, ...]) -> SceneIndex:
        found = self._scenes.get(names)
        if found is None:
            if len(self._scenes) >= _MAX_ENTRIES:
                self._scenes.clear()
            rows = np.asarray([self.row_of[n] for n in names], dtype=np.int64)
            found = self._scenes[names] = SceneIndex(self.domain, rows)
        return found

    def rows(self, names: tuple[str, ...]) -> IntArray:
        """Domain rows of a group of object names (all known; KeyError otherwise)."""
        held = self._by_identity.get(id(names))
        if held is not None and held[0] is names:
            return held[1]
        found = self._groups.get(names)
        if found is None:
            if len(self._groups) >= _MAX_ENTRIES:
                self._groups.clear()
            found = np.asarray([self.row_of[n] for n in names], dtype=np.int64)
            self._groups[names] = found
        if len(self._by_identity) >= _MAX_ENTRIES:
            self._by_identity.clear()
        # Keeps `names` alive, so its id cannot be reused while the entry stands.
        self._by_identity[id(names)] = (names, found)
        return found


_INDEXES: dict[int, DomainIndex] = {}


def domain_index(domain: Domain) -> DomainIndex:
    """The index of `domain` (by identity: a domain is immutable)."""
    found = _INDEXES.get(id(domain))
    if found is None or found.domain is not domain:
        if len(_INDEXES) >= _MAX_DOMAINS:
            _INDEXES.clear()
        found = _INDEXES[id(domain)] = DomainIndex(domain)
    return found
