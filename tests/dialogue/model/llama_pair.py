"""What the `_llama` tests run: a prefix, then right-padded rows on its cache, on both models;
and one model's pass one position at a time against its whole pass."""

from __future__ import annotations

from typing import Any

import torch

from dialogue.model._kv_cache import KvCache


def cached_padded_batch(
    ours: Any, theirs: Any, prefix: list[int], rows: list[list[int]], pad: int
) -> tuple[torch.Tensor, torch.Tensor, KvCache, Any]:
    """The service's `score` path on both: `prefix` run once, then `rows` of unequal length,
    right-padded with `pad`, on top of its cache repeated per row. Returns (our hidden states,
    transformers', our cache, theirs); only each row's real positions are meant to agree."""
    from transformers import DynamicCache

    start = torch.tensor([prefix])
    width = max(map(len, rows))
    ids = torch.full((len(rows), width), pad)
    mask = torch.zeros((len(rows), len(prefix) + width), dtype=torch.long)
    mask[:, : len(prefix)] = 1
    for b, row in enumerate(rows):
        ids[b, : len(row)] = torch.tensor(row)
        mask[b, len(prefix) : len(prefix) + len(row)] = 1
    with torch.inference_mode():
        our_cache, their_cache = KvCache(), DynamicCache()
        ours.model(input_ids=start, cache=our_cache)
        theirs.model(input_ids=start, cache=their_cache, use_cache=True)
        for k, v in zip(our_cache.layers, their_cache.layers, strict=True):
            assert (k[0] - v.keys).abs().max().item() < 1e-4
        our_cache.repeat_batch(len(rows))
        their_cache.batch_repeat_interleave(len(rows))
        got = ours.model(input_ids=ids, attention_mask=mask, cache=our_cache).last_hidden_state
        expected = theirs.model(
            input_ids=ids, attention_mask=mask, cache=their_cache, use_cache=True
        ).last_hidden_state
    return got, expected, our_cache, their_cache


def one_position_at_a_time(
    model: Any, ids: list[int]
) -> tuple[torch.Tensor, torch.Tensor, KvCache]:
    """`model`'s hidden states for `ids` in one pass, then fed one position at a time on a
    growing cache: (whole, stepped, the cache). The two are meant to agree."""
    with torch.inference_mode():
        whole = model.model(input_ids=torch.tensor([ids])).last_hidden_state[0]
        cache = KvCache()
        steps = [
            model.model(input_ids=torch.tensor([[i]]), cache=cache).last_hidden_state[0, 0]
            for i in ids
        ]
    return whole, torch.stack(steps), cache
