"""The training loops' forward pass: the decoder's last hidden state at the positions a batch's
loss reads, the numbers one right-padded pass over the batch gives, for fewer token-passes.

A padded batch of B rows, W tokens wide, costs B·W token-passes, and two parts of that are
waste that no number the loss reads depends on (attention is causal, so a position sees only
the positions before it, and padded positions are masked out):

- the tokens every row starts with (the parser's instruction line, 23 tokens, and the
  `Object:` after it, of its corpus's 95-token mean answer) are computed B times over. They run
  once here, and every row attends to the same keys and values, so their gradient sums over the
  rows as in the padded pass;
- a short row is padded to the batch's longest (21% of the parser corpus's shuffled batch
  tokens). The rows are sorted by length and run in `groups` parts, each padded only to its
  own longest.

The batch is the same examples, so the loss and its gradient are the padded pass's up to float
rounding (the tests compare the two), and the loop's order of examples is untouched.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dialogue.model.torch_backend import common_prefix_len

# Parts a batch runs in, by length: each part is one more pass, and each pass pads less. On the
# parser's corpus three parts took the fewest seconds a step, two within 3% of it and four more
# (`python -m evals.bench_training`, docs/parsing.md#training).
LENGTH_GROUPS = 3

# (decoder, rows, positions, pad_id) -> the hidden states at those positions, in row order.
HiddenStates = Callable[[Any, Sequence[Sequence[int]], Sequence[Sequence[int]], int], Any]


@dataclass(frozen=True, slots=True)
class ForwardPlan:
    """How `hidden_states_at` runs a batch: the leading tokens run once, then each group of rows
    (indices into the batch, shortest first) in one pass padded to its longest."""

    shared: int
    groups: tuple[tuple[int, ...], ...]

    def token_passes(self, rows: Sequence[Sequence[int]]) -> int:
        """Token positions the plan runs over `rows`, the batch it was made for."""
        return self.shared + sum(
            len(group) * (max(len(rows[b]) for b in group) - self.shared) for group in self.groups
        )


def plan_forward(
    rows: Sequence[Sequence[int]], positions: Sequence[Sequence[int]], groups: int = LENGTH_GROUPS
) -> ForwardPlan:
    """The plan for reading `positions[b]` of each row `b`, checked. Rows with no positions are
    in no group, since nothing the loss reads comes from them."""
    if len(rows) != len(positions):
        raise ValueError(f"{len(rows)} rows but positions for {len(positions)}")
    if groups < 1:
        raise ValueError(f"groups must be at least 1, not {groups}")
    for b, (row, wanted) in enumerate(zip(rows, positions, strict=True)):
        outside = [p for p in wanted if not 0 <= p < len(row)]
        if outside:
            raise ValueError(f"row {b} has {len(row)} tokens: position {outside[0]} is outside it")
    live = [b for b in range(len(rows)) if positions[b]]
    if not live:
        raise ValueError("no positions to read")
    # The shared part stops before the first position read, so every read lies in a row's own
    # part and each run row has at least one token of its own.
    shared = min(common_prefix_len([rows[b] for b in live]), *(min(positions[b]) for b in live))
    by_length = sorted(live, key=lambda b: len(rows[b]))
    parts = np.array_split(np.array(by_length), min(groups, len(by_length)))
    return ForwardPlan(shared, tuple(tuple(int(b) for b in part) for part in parts))


def hidden_states_at(
    decoder: Any,
    rows: Sequence[Sequence[int]],
    positions: Sequence[Sequence[int]],
    pad_id: int,
    *,
    groups: int = LENGTH_GROUPS,
) -> Any:
    """The last hidden state at each of `positions[b]` in row `b`, stacked in row order and then
    in the order given: a tensor of (number of positions, hidden size), run as `plan_forward`
    plans it.

    `decoder` is the transformer body (a `LlamaModel`: ids in, hidden states out).
    """
    import torch

    plan = plan_forward(rows, positions, groups)
    shared = plan.shared
    live = sorted(b for group in plan.groups for b in group)  # row order
    prefix = _run_prefix(decoder, list(rows[live[0]][:shared])) if shared else None
    picked: dict[int, Any] = {}
    for members in plan.groups:
        width = max(len(rows[b]) for b in members) - shared
        ids = torch.full((len(members), width), pad_id, dtype=torch.long)
        mask = torch.zeros((len(members), shared + width), dtype=torch.long)
        mask[:, :shared] = 1
        for i, b in enumerate(members):
            own = rows[b][shared:]
            ids[i, : len(own)] = torch.tensor(list(own))
            mask[i, shared : shared + len(own)] = 1
        out = decoder(
            input_ids=ids,
            attention_mask=mask,
            cache=_shared_cache(prefix, len(members)),
            use_cache=prefix is not None,
        )
        for i, b in enumerate(members):
            picked[b] = out.last_hidden_state[i, [p - shared for p in positions[b]]]
    return torch.cat([picked[b] for b in live])


def padded_hidden_states_at(
    decoder: Any, rows: Sequence[Sequence[int]], positions: Sequence[Sequence[int]], pad_id: int
) -> Any:
    """What `hidden_states_at` computes, as the loops computed it before: one pass over every row
    padded to the longest. The reference its tests and `evals.bench_training` compare it with."""
    import torch

    width = max(len(row) for row in rows)
    ids = torch.full((len(rows), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(rows), width), dtype=torch.long)
    for b, row in enumerate(rows):
        ids[b, : len(row)] = torch.tensor(list(row))
        mask[b, : len(row)] = 1
    hidden = decoder(input_ids=ids, attention_mask=mask, use_cache=False).last_hidden_state
    return torch.cat([hidden[b, list(wanted)] for b, wanted in enumerate(positions) if wanted])


def _run_prefix(decoder: Any, ids: list[int]) -> list[tuple[Any, Any]]:
    """Each layer's keys and values over `ids` (batch 1), still attached to the graph."""
    import torch
    from transformers import DynamicCache

    cache: Any = DynamicCache()
    decoder(input_ids=torch.tensor([ids]), cache=cache, use_cache=True)
    return [(layer.keys, layer.values) for layer in cache.layers]


def _shared_cache(prefix: list[tuple[Any, Any]] | None, rows: int) -> Any:
    """A cache that holds the prefix's keys and values for `rows` rows, as views of one copy
    (the forward pass concatenates onto them into new tensors, leaving the prefix as it is)."""
    if prefix is None:
        return None
    from transformers import DynamicCache

    return DynamicCache(
        ddp_cache_data=[
            (keys.expand(rows, -1, -1, -1), values.expand(rows, -1, -1, -1))
            for keys, values in prefix
        ]
    )
