"""Greedy decoding with prompt lookup: the same tokens as plain greedy decoding, in fewer passes.

On this CPU a forward pass of SmolLM2-135M costs about the same for one token as for ten: the
time goes to the per-layer overhead, not the arithmetic. A question's wording copies much of its
prompt (the object's name, the list of choices, words of the draft), so the tokens that followed
the latest n-gram where it last occurred in the prompt are a good guess at what comes next.
Each pass feeds the last chosen token plus up to `MAX_DRAFT` guessed ones, keeps the guesses
that greedy decoding would have chosen anyway (the argmax at each position), adds the argmax
after the last kept one, and drops the rest from the key/value cache. What comes out is exactly
the greedy continuation, up to ties and the rounding differences between one-token and
many-token passes; a real-model test compares the two.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

MAX_DRAFT = 10
MAX_NGRAM = 3


def draft_tokens(context: Sequence[int], limit: int = MAX_DRAFT) -> list[int]:
    """The tokens that followed the latest earlier occurrence of the context's last n-gram
    (the longest n up to MAX_NGRAM that occurred before), at most `limit` of them."""
    size = len(context)
    for n in range(min(MAX_NGRAM, size - 1), 0, -1):
        tail = list(context[size - n :])
        for start in range(size - n - 1, -1, -1):
            if list(context[start : start + n]) == tail:
                follow = list(context[start + n : start + n + limit])
                if follow:
                    return follow
    return []


def greedy_lookup(
    forward: Callable[[list[int]], Any],
    crop: Callable[[int], None],
    first_logits: Any,
    context: list[int],
    advance: Callable[[int, float], bool],
    deadline: float,
) -> bool:
    """Decode greedily from `first_logits` (the next token's logits, shape [vocab]).

    `forward(ids)` runs `ids` on the cache and returns their logits ([len(ids), vocab]);
    `crop(n)` drops the cache's last n positions; `advance(token, log_prob)` records a token
    and says whether to go on. `context` is the prompt's ids, for the lookup. Returns False when
    the deadline stopped it (the caller marks the sample as cut by time).
    """
    import torch

    log_probs = torch.log_softmax(first_logits.float(), dim=-1)
    token = int(log_probs.argmax())
    seen = [*context, token]
    if not advance(token, float(log_probs[token])):
        return True
    step_s = 0.0
    while True:
        if time.perf_counter() + step_s > deadline:
            return False
        started = time.perf_counter()
        draft = draft_tokens(seen)
        logits = forward([token, *draft])
        rows = torch.log_softmax(logits.float(), dim=-1)
        best = rows.argmax(dim=-1).tolist()
        kept = 0
        while kept < len(draft) and best[kept] == draft[kept]:
            kept += 1
        if len(draft) > kept:
            crop(len(draft) - kept)
        emitted = [*draft[:kept], int(best[kept])]
        for i, tok in enumerate(emitted):
            seen.append(tok)
            if not advance(tok, float(rows[i, tok])):
                return True
        token = emitted[-1]
        step_s = time.perf_counter() - started
