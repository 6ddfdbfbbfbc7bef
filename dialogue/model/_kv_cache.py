"""What `TorchModel` keeps between calls: keys and values, never written to once stored.

Two kinds, each in a small LRU (`Lru`): a prefix's (the instructions, minus their last token:
`PrefixState`) and a prepared question's (the prefix's cache extended by the question's tokens:
`PreparedRow`). A call runs on a new `KvCache` made of views of them (`cache_over`): the
forward pass appends by concatenation into new tensors (and `repeat_batch` replaces them), so
the stored tensors stay as they were.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, TypeVar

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


class KvCache:
    """The keys and values of one forward pass's positions so far, per layer, each (batch,
    key/value heads, positions, head width). A layer's update concatenates into new tensors, so
    the tensors a cache was made over are never written to."""

    def __init__(self, layers: Layers = ()) -> None:
        self._layers: list[tuple[torch.Tensor, torch.Tensor]] = list(layers)

    @property
    def layers(self) -> Layers:
        return tuple(self._layers)

    def seq_length(self) -> int:
        return int(self._layers[0][0].shape[2]) if self._layers else 0

    def update(
        self, index: int, keys: torch.Tensor, values: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Append a layer's new keys and values; return all of that layer's."""
        import torch

        if index == len(self._layers):
            self._layers.append((keys, values))
        elif index < len(self._layers):
            old_keys, old_values = self._layers[index]
            self._layers[index] = (
                torch.cat((old_keys, keys), dim=2),
                torch.cat((old_values, values), dim=2),
            )
        else:
            raise IndexError(f"layer {index} updated before layer {len(self._layers)}")
        return self._layers[index]

    def crop(self, drop: int) -> None:
        """Drop the last `drop` positions of every layer."""
        if not 0 <= drop <= self.seq_length():
            raise ValueError(f"cannot drop {drop} of {self.seq_length()} positions")
        keep = self.seq_length() - drop
        self._layers = [(k[:, :, :keep], v[:, :, :keep]) for k, v in self._layers]

    def repeat_batch(self, times: int) -> None:
        """Each batch row repeated `times` times in place (row 0 `times` times, then row 1...)."""
        if times < 1:
            raise ValueError(f"cannot repeat the batch {times} times")
        self._layers = [
            (k.repeat_interleave(times, dim=0), v.repeat_interleave(times, dim=0))
            for k, v in self._layers
        ]

    def select_batch(self, rows: torch.Tensor) -> None:
        """Keep only the batch rows `rows`, in that order."""
        self._layers = [(k[rows], v[rows]) for k, v in self._layers]


def cache_over(layers: Layers, length: int) -> KvCache:
    """A new cache over the first `length` positions of `layers`, as views (empty for no
    layers or no length)."""
    if not layers or length == 0:
        return KvCache()
    stored = int(layers[0][0].shape[2])
    if not 0 < length <= stored:
        raise ValueError(f"cannot make a cache over {length} of {stored} positions")
    return KvCache(tuple((k[:, :, :length], v[:, :, :length]) for k, v in layers))
