"""Time a step of the parser adapter's training by how its forward pass runs.

    python -m evals.bench_training [--steps 6] [--threads 2] [--groups 1 2 3 4]

The first `--steps` batches of the shipped command's schedule (its corpus of 7,040 answers,
batch 16, the shuffled order), with the shipped LoRA settings, each run forward and backward:
once as one right-padded pass over the batch (`padded`, how the loop ran before), then with
`dialogue.model.training_forward.hidden_states_at` (the shared prefix run once, the rows in
1 to 4 groups of like length). The weights stay as they are between steps, so every variant
sees the same numbers, and the variants take turns on each batch. Prints, per variant, the median
seconds of a forward and backward pass, the token-passes it ran, and how far its losses are from
the padded pass's.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from typing import Any

import numpy as np

from dialogue.model.lora import TARGET_MODULES, batch_schedule, encoder, load_base
from dialogue.model.training_forward import (
    HiddenStates,
    hidden_states_at,
    padded_hidden_states_at,
    plan_forward,
)
from dialogue.parsing.training.adapter import Example, batch_loss, examples, marks
from dialogue.parsing.training.corpus import generate_corpus


def token_passes(batch: list[Example], groups: int | None) -> int:
    """Token positions a variant runs: `None` is the padded pass."""
    rows = [ex.ids for ex in batch]
    if groups is None:
        return len(rows) * max(len(row) for row in rows)
    return plan_forward(rows, marks(batch), groups).token_passes(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6, help="batches timed per variant")
    ap.add_argument("--rows", type=int, default=7040)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--groups", type=int, nargs="+", default=[1, 2, 3, 4])
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps must be at least 1, not {args.steps}")

    from peft import LoraConfig, get_peft_model

    base, tokenizer, _ = load_base(args.threads)
    rows = generate_corpus(args.rows, np.random.default_rng(args.seed))
    data = examples(rows, encoder(tokenizer))
    batch_at = batch_schedule([len(ex.ids) for ex in data], args.batch, args.seed, by_length=False)
    batches = [[data[i] for i in batch_at(step)] for step in range(args.steps)]
    config = LoraConfig(
        r=16, lora_alpha=32, lora_dropout=0.0, target_modules=list(TARGET_MODULES), bias="none"
    )
    model = get_peft_model(base, config)
    model.train()
    pad_id = int(tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0)

    variants: list[tuple[str, HiddenStates, int | None]] = [
        ("padded", padded_hidden_states_at, None)
    ]
    for groups in args.groups:
        grouped = functools.partial(hidden_states_at, groups=groups)
        variants.append((f"shared prefix, {groups} group(s)", grouped, groups))
    print(f"{args.steps} batches of {args.batch}, {args.threads} thread(s)")
    # One untimed pass first (the first allocations are slow), then the variants take turns on
    # each batch, so a change in the machine's load touches them alike.
    batch_loss(model, batches[0], pad_id).backward()
    seconds: dict[str, list[float]] = {name: [] for name, _, _ in variants}
    losses: dict[str, list[float]] = {name: [] for name, _, _ in variants}
    for batch in batches:
        for name, forward, _ in variants:
            model.zero_grad()
            start = time.perf_counter()
            loss: Any = batch_loss(model, batch, pad_id, forward)
            loss.backward()
            seconds[name].append(time.perf_counter() - start)
            losses[name].append(float(loss.detach()))
    for name, _, groups in variants:
        passes = sum(token_passes(b, groups) for b in batches) / len(batches)
        drift = max(abs(a - b) for a, b in zip(losses[name], losses["padded"], strict=True))
        print(
            f"{name:28s} median {statistics.median(seconds[name]):6.2f} s a step "
            f"(min {min(seconds[name]):.2f}), {passes:7.0f} token-passes a batch, "
            f"losses within {drift:.1e} of padded"
        )


if __name__ == "__main__":
    main()
