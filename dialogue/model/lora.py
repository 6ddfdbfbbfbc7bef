"""The LoRA fine-tuning loop both adapters share: the parser's (`clarify train-adapter`) and the
phrasing one (`clarify train-phrasing`).

A task brings its examples and a batch loss; both tasks' losses read the hidden states through
`training_forward.hidden_states_at` (the batch's shared prefix run once, its rows in groups of
like length: the numbers of one padded pass, for fewer token-passes). This module loads the base
weights as the server loads them (the float32 conversion of the same GGUF file), wraps them with
peft LoRA on every projection, and runs AdamW (under bfloat16 autocast where this CPU's bfloat16
products are fast, `forward_precision`) with a linear warmup and a cosine decay. Runs are seeded
and checkpointed every `checkpoint_every` steps in the work dir; a run killed midway resumes from
its last checkpoint when started again with the same arguments. The adapter is written as
`adapter.safetensors` (the A/B matrices in bfloat16); the task writes the manifest.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from dialogue.model._adapters import ADAPTER_FILE, MANIFEST_FILE
from dialogue.model._precision import fast_bfloat16
from dialogue.model.weights import sha256_file

TARGET_MODULES = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
# With --group-by-length, examples are sorted by length within windows of this many batches of
# the shuffled order: wide enough that a batch pads little, narrow enough that a batch still mixes
# question kinds and styles (which length correlates with).
LENGTH_WINDOW_BATCHES = 8


class TokenisedExample(Protocol):
    """What the loop needs of a task's example: its input ids (their count is its length)."""

    @property
    def ids(self) -> Sequence[int]: ...


Example = TypeVar("Example", bound=TokenisedExample)
BatchLoss = Callable[[Any, list[Any], int], Any]


@dataclass(frozen=True, slots=True)
class TrainedAdapter:
    """What a run produced: steps done, the loss curve, the adapter file's sha256 and size."""

    steps: int
    curve: tuple[tuple[int, float], ...]
    adapter_sha256: str
    adapter_bytes: int


def add_training_arguments(
    ap: argparse.ArgumentParser, *, steps: int, batch: int, lr: float, work_dir: str, out: str
) -> None:
    """The loop's options, with the task's defaults."""
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument(
        "--stop-after",
        type=int,
        default=None,
        help="end the run at this step (the schedule stays planned over --steps)",
    )
    ap.add_argument("--batch", type=int, default=batch)
    ap.add_argument(
        "--group-by-length",
        action="store_true",
        help="batch examples of like length together (less padding, so faster steps)",
    )
    ap.add_argument("--rank", type=int, default=16)
    ap.add_argument("--alpha", type=int, default=32)
    ap.add_argument("--lr", type=float, default=lr)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--checkpoint-every", type=int, default=25)
    ap.add_argument("--keep-checkpoint", action="store_true")
    ap.add_argument("--work-dir", default=work_dir)
    ap.add_argument("--out", default=out)
    ap.add_argument(
        "--score-only", action="store_true", help="only (re)score the adapter in --out on dev"
    )


def encoder(tokenizer: Any) -> Callable[[str], list[int]]:
    """Text to token ids, without special tokens: how both tasks tokenise their examples."""

    def encode(text: str) -> list[int]:
        return list(tokenizer(text, add_special_tokens=False)["input_ids"])

    return encode


def write_manifest(
    args: argparse.Namespace,
    trained: TrainedAdapter,
    *,
    program: str,
    base_sha: str,
    started: float,
    data: dict[str, Any],
) -> dict[str, Any]:
    """Write `manifest.json` beside the adapter in `args.out`: the task's record of its data
    (`data`: corpus sha256, rows, counts), then the base weights, the run and the adapter file;
    `program` is the command's name (`train-adapter`)."""
    manifest: dict[str, Any] = {
        "base_weights_sha256": base_sha,
        **data,
        "seed": args.seed,
        "steps": trained.steps,
        "schedule_steps": args.steps,
        "hyperparameters": hyperparameters(args),
        "loss_curve": [list(point) for point in trained.curve],
        "train_seconds": round(time.perf_counter() - started, 1),
        "threads": args.threads,
        "command": f"clarify {program} " + " ".join(args.argv),
        "adapter_file": ADAPTER_FILE,
        "adapter_sha256": trained.adapter_sha256,
        "adapter_bytes": trained.adapter_bytes,
    }
    path = Path(args.out) / MANIFEST_FILE
    path.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def run_training_cli(
    argv: list[str] | None,
    parser: argparse.ArgumentParser,
    train: Callable[[argparse.Namespace], dict[str, Any]],
    score: Callable[[argparse.Namespace], dict[str, Any]],
) -> int:
    """A training command: `train(args)` writes an adapter and returns its manifest, or, with
    --score-only, `score(args)` scores the adapter in --out again. `args.argv` keeps the raw
    arguments for the manifest's command line."""
    raw = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(raw)
    args.argv = raw
    if args.score_only:
        print(f"dev score: {score(args)['dev_score']}")
        return 0
    manifest = train(args)
    print(
        f"adapter written to {args.out} ({manifest['adapter_bytes'] / 1e6:.1f} MB) in "
        f"{manifest['train_seconds']:.0f} s; final loss {manifest['loss_curve'][-1][1]}"
    )
    return 0


def hyperparameters(args: argparse.Namespace) -> dict[str, Any]:
    """The manifest's record of the loop's settings."""
    return {
        "rank": args.rank,
        "alpha": args.alpha,
        "scale": args.alpha / args.rank,
        "lr": args.lr,
        "batch": args.batch,
        "target_modules": list(TARGET_MODULES),
        "schedule": f"linear warmup 5%, cosine to 10% over {args.steps} steps",
        "batches": (
            f"grouped by length within {LENGTH_WINDOW_BATCHES}-batch windows"
            if args.group_by_length
            else "shuffled"
        ),
        "dtype": "float32 weights, bfloat16 autocast" if fast_bfloat16() else "float32",
    }


def forward_precision() -> contextlib.AbstractContextManager[Any]:
    """What a task's batch loss runs its forward pass under: bfloat16 autocast on a CPU with fast
    bfloat16 products, float32 elsewhere (on a 2-core AVX2 CPU a step of the parser's loop took
    331 s under autocast against 10 s in float32)."""
    import torch

    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=fast_bfloat16())


def load_base(threads: int) -> tuple[Any, Any, str]:
    """The float32 base model and tokenizer, from the server's conversion cache, and the GGUF's
    sha256."""
    import torch
    from transformers import AutoModelForCausalLM, PreTrainedTokenizerFast

    from dialogue.model.weights import ensure_converted, find_weights

    torch.set_num_threads(threads)
    directory = ensure_converted(None)
    tokenizer = PreTrainedTokenizerFast.from_pretrained(directory, local_files_only=True)
    model = AutoModelForCausalLM.from_pretrained(
        directory, local_files_only=True, dtype=torch.float32
    )
    return model, tokenizer, sha256_file(find_weights())


def batch_schedule(
    lengths: Sequence[int], batch: int, seed: int, *, by_length: bool
) -> Callable[[int], list[int]]:
    """The examples (as indices into `lengths`) that a step trains on.

    Shuffled: the examples in one seeded order (`seed + 1`), `batch` at a time, wrapping round
    the end. By length: that order cut into windows of `LENGTH_WINDOW_BATCHES` batches, each
    window sorted by length (stably) and cut into batches, and the epoch's batches shuffled again
    (`seed + 2`); every example is trained once an epoch, and the last batch of a window may be
    short. A batch is padded to its longest example, so sorting removes most of the padding.
    """
    if batch < 1:
        raise ValueError(f"batch must be at least 1, not {batch}")
    n = len(lengths)
    if n == 0:
        raise ValueError("no training examples")
    order = [int(i) for i in np.random.default_rng(seed + 1).permutation(n)]
    if not by_length:
        return lambda step: [order[(step * batch + i) % n] for i in range(batch)]
    window = batch * LENGTH_WINDOW_BATCHES
    batches: list[list[int]] = []
    for start in range(0, n, window):
        chunk = sorted(order[start : start + window], key=lengths.__getitem__)
        batches += [chunk[j : j + batch] for j in range(0, len(chunk), batch)]
    plan = [batches[int(k)] for k in np.random.default_rng(seed + 2).permutation(len(batches))]
    return lambda step: list(plan[step % len(plan)])


def train_lora(
    base: Any,
    tokenizer: Any,
    data: Sequence[Example],
    batch_loss: BatchLoss,
    args: argparse.Namespace,
) -> TrainedAdapter:
    """Train a LoRA adapter on `data` with `batch_loss(model, batch, pad_id)` and write it to
    `args.out`, with denormals flushed to zero while it lasts; `--group-by-length` batches the
    examples by their token counts (`batch_schedule`).

    LoRA's B matrices start at zero: their small updates are denormal floats for a while, and
    denormal arithmetic on CPU is many times slower. Flushing is processor state for the whole
    process (numpy and every other library see it), so it is switched off again afterwards.
    """
    import torch

    torch.set_flush_denormal(True)
    try:
        return _train(base, tokenizer, data, batch_loss, args)
    finally:
        torch.set_flush_denormal(False)


def run_key(data: Sequence[Any], args: argparse.Namespace) -> str:
    """What a checkpoint must share with the run that resumes it: the examples and every
    setting that shapes the updates (a checkpoint from before this key is resumed unchecked)."""
    settings = {
        k: getattr(args, k)
        for k in ("steps", "batch", "rank", "alpha", "lr", "seed", "group_by_length")
    }
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode())
    for example in data:
        digest.update(repr(example).encode())
    return digest.hexdigest()


def _train(
    base: Any,
    tokenizer: Any,
    data: Sequence[Example],
    batch_loss: BatchLoss,
    args: argparse.Namespace,
) -> TrainedAdapter:
    import torch
    from peft import (
        LoraConfig,
        get_peft_model,
        get_peft_model_state_dict,
        set_peft_model_state_dict,
    )
    from safetensors.torch import save_file

    batch_at = batch_schedule(
        [len(ex.ids) for ex in data], args.batch, args.seed, by_length=args.group_by_length
    )
    config = LoraConfig(
        r=args.rank,
        lora_alpha=args.alpha,
        lora_dropout=0.0,
        target_modules=list(TARGET_MODULES),
        bias="none",
    )
    model = get_peft_model(base, config)
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    total_steps = int(args.steps)
    warmup = max(1, total_steps // 20)

    def lr_at(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        # a one-step run is all warmup: the decay's span is kept above zero for the step after
        span = max(1, total_steps - warmup)
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - warmup) / span))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, lr_at)
    work = Path(args.work_dir)
    work.mkdir(parents=True, exist_ok=True)
    ckpt = work / "checkpoint.pt"
    step, curve = 0, []
    run = run_key(data, args)
    if ckpt.is_file():
        state = torch.load(ckpt, weights_only=False)
        if state.get("run", run) != run:
            raise ValueError(
                f"{ckpt} holds a checkpoint of another run (another corpus or other settings), "
                "so resuming from it would mix two runs: remove it or name another --work-dir"
            )
        set_peft_model_state_dict(model, state["lora"])
        optimiser.load_state_dict(state["optimiser"])
        scheduler.load_state_dict(state["scheduler"])
        step, curve = int(state["step"]), list(state["curve"])
        print(f"resumed at step {step}", flush=True)
    model.train()
    pad_id = int(tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0)
    running: list[float] = []
    tick = time.perf_counter()
    # The schedule is planned over --steps; --stop-after ends the run earlier, at a step that a
    # checkpoint may already hold (so a run can be cut short without training again).
    stop = args.steps if args.stop_after is None else min(args.stop_after, args.steps)
    while step < stop:
        loss = batch_loss(model, [data[i] for i in batch_at(step)], pad_id)
        optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimiser.step()
        scheduler.step()
        step += 1
        running.append(float(loss.detach()))
        if step % args.log_every == 0 or step == stop:
            mean = sum(running) / len(running)
            curve.append([step, round(mean, 4)])
            rate = len(running) / (time.perf_counter() - tick)
            print(f"step {step}/{args.steps} loss {mean:.4f} ({rate:.2f} steps/s)", flush=True)
            running, tick = [], time.perf_counter()
        if step % args.checkpoint_every == 0 and step < args.steps:
            torch.save(
                {
                    "lora": get_peft_model_state_dict(model),
                    "optimiser": optimiser.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "step": step,
                    "curve": curve,
                    "run": run,
                },
                ckpt,
            )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lora = {
        k: v.detach().to(torch.bfloat16).contiguous()
        for k, v in get_peft_model_state_dict(model).items()
    }
    save_file(lora, str(out / ADAPTER_FILE))
    if ckpt.is_file() and not args.keep_checkpoint:
        ckpt.unlink()
    return TrainedAdapter(
        step,
        tuple((int(s), float(v)) for s, v in curve),
        sha256_file(out / ADAPTER_FILE),
        (out / ADAPTER_FILE).stat().st_size,
    )
