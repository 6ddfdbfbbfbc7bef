"""What `TransformersModel` keeps between calls: keys and values, never written to once stored.

Two kinds, each in a small LRU (`Lru`): a prefix's (the instructions, minus their last token:
`PrefixState`) and a prepared question's (the prefix's cache extended by the question's tokens:
`PreparedRow`). A call runs on a new `DynamicCache` made of views of them (`cache_over`): the
forward pass appends by concatenation into new tensors (and `batch_repeat_interleave` replaces
them), so the stored tensors stay as they were.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

if TYPE_CHECKING:
    import torch

Layers = tuple[tuple["torch.Tensor", "torch.Tensor"], ...]
K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


@dataclass(frozen=True, slots=True)
class PrefixState:
    """Keys and values of the prefix minus its last token."""

    layers: Layers
    cached_len: int
    last_token: tuple[int, ...]  # () for an empty prefix, else the prefix's last token id


@dataclass(frozen=True, slots=True)
class PreparedRow:
    """Keys and values of a prefix's cache extended by `row` (the prefix's last token, then the
    prepared text's tokens)."""

    layers: Layers
    row: tuple[int, ...]


class Lru(Generic[K, V]):
    """At most `size` entries; reading one makes it the most recent, adding one past the bound
    drops the least recent."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"an LRU holds at least 1 entry, not {size}")
        self.size = size
        self._entries: OrderedDict[K, V] = OrderedDict()

    def get(self, key: K) -> V | None:
        value = self._entries.get(key)
        if value is not None:
            self._entries.move_to_end(key)
        return value

    def put(self, key: K, value: V) -> None:
        self._entries[key] = value
        self._entries.move_to_end(key)
        if len(self._entries) > self.size:
            self._entries.popitem(last=False)

    def items(self) -> Iterator[tuple[K, V]]:
        """Least recent first; reading them makes none more recent."""
        return iter(list(self._entries.items()))

    def keys(self) -> list[K]:
        return list(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


def cache_over(layers: Layers, length: int) -> Any:
    """A new DynamicCache over the first `length` positions of `layers`, as views (empty for no
    layers or no length)."""
    from transformers import DynamicCache

    if not layers or length == 0:
        return DynamicCache()
    return DynamicCache(ddp_cache_data=[(k[:, :, :length], v[:, :, :length]) for k, v in layers])


def layers_of(cache: Any) -> Layers:
    """The keys and values a forward pass left in `cache`, to keep."""
    return tuple((layer.keys, layer.values) for layer in cache.layers)
