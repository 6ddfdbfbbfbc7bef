"""Fine-tune SmolLM2-135M-Instruct with LoRA (peft) on the corpus, as per-check yes/no replies.

    clarify train-adapter --rows 4800 --steps 300 --batch 16 --lr 4e-4 --seed 0 --threads 1 \
        --work-dir runs/adapter --out dialogue/adapters/parser-lora

Each training example is one answer: prefix + prompt + all its check lines
(`dialogue.parsing._items`), tokenised the way `TransformersModel.classify` tokenises them, and
the loss is the cross-entropy of each check's reply (" yes", " no" or " unsure") at the check's
last token, over that check's replies only: exactly the distribution the parser reads. The
base weights are loaded as the server loads them (the float32 conversion of the same GGUF file);
the LoRA weights train in float32 under bfloat16 autocast. Runs are seeded and checkpointed
every `--checkpoint-every` steps in the work dir; a run killed midway resumes from its last
checkpoint when started again with the same arguments.

The output folder holds `adapter.safetensors` (the LoRA A/B matrices, bfloat16) and
`manifest.json` (base weights and corpus sha256, seed, steps, hyperparameters, loss curve,
dev score, the command to reproduce, and the adapter file's sha256).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing._asked import AskConfirm, Asked, AskFeatures, AskLocation, ParseContext
from dialogue.parsing._items import check_segments, check_targets, checks, item_prefix
from dialogue.parsing.training.corpus import corpus_hash, generate_corpus

TARGET_MODULES = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
ADAPTER_FILE = "adapter.safetensors"
MANIFEST_FILE = "manifest.json"


def row_inputs(row: dict[str, Any]) -> tuple[Asked, ParseContext]:
    """A corpus row as the parser sees it."""
    obj = row["object"]
    context = ParseContext(
        obj["name"],
        tuple((str(k), str(v)) for k, v in obj["features"].items()),
        tuple((k, tuple(v)) for k, v in row["feature_values"].items()),
        tuple((str(i), str(lb)) for i, lb in row["locations"]),
    )
    q = row["question"]
    asked: Asked
    if q["kind"] == "features":
        asked = AskFeatures(tuple(q["features"]))
    elif q["kind"] == "confirm":
        asked = AskConfirm(q["text"])
    else:
        asked = AskLocation(tuple((str(k), str(v)) for k, v in q["locations"].items()))
    return asked, context


@dataclass(frozen=True, slots=True)
class Example:
    """One answer's input ids and, per trained check, (position, reply ids, index of the target)."""

    ids: tuple[int, ...]
    marks: tuple[tuple[int, tuple[int, ...], int], ...]


def examples(rows: list[dict[str, Any]], encode: Any) -> list[Example]:
    """One example per answer. An unclear answer trains only its clarity check
    (`check_targets`); every check line is in its input all the same, as at parse time."""
    from dialogue.model.transformers_backend import segment_ids

    prefix_ids = encode(item_prefix())
    reply_ids: dict[str, int] = {}
    out: list[Example] = []
    for row in rows:
        asked, context = row_inputs(row)
        segments, choices = check_segments(row["answer"], asked, context)
        ids, marks = segment_ids(encode, segments, choices)
        targets = dict(check_targets(asked, row["expected"]))
        trained = []
        for check, mark in zip(checks(asked), marks, strict=True):
            if check not in targets:
                continue
            for r in check.replies:
                if r not in reply_ids:
                    (reply_ids[r],) = encode(r)
            options = tuple(reply_ids[r] for r in check.replies)
            trained.append((len(prefix_ids) + mark, options, check.replies.index(targets[check])))
        out.append(Example(tuple(prefix_ids + ids), tuple(trained)))
    return out


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _batch_loss(model: Any, batch: list[Example], pad_id: int) -> Any:
    import torch

    width = max(len(ex.ids) for ex in batch)
    input_ids = torch.full((len(batch), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(batch), width), dtype=torch.long)
    rows, positions = [], []
    for b, ex in enumerate(batch):
        input_ids[b, : len(ex.ids)] = torch.tensor(ex.ids)
        mask[b, : len(ex.ids)] = 1
        for position, _, _ in ex.marks:
            rows.append(b)
            positions.append(position)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        hidden = model.base_model.model.model(
            input_ids=input_ids, attention_mask=mask, use_cache=False
        )
        picked = hidden.last_hidden_state[torch.tensor(rows), torch.tensor(positions)]
        logits = model.base_model.model.lm_head(picked).float()
    losses = []
    i = 0
    for ex in batch:
        for _, options, target in ex.marks:
            row = torch.log_softmax(logits[i, list(options)], dim=-1)
            losses.append(-row[target])
            i += 1
    return torch.stack(losses).mean()


def load_base(threads: int) -> tuple[Any, Any, str]:
    """The float32 base model and tokenizer, from the server's conversion cache."""
    import torch
    from transformers import AutoModelForCausalLM, PreTrainedTokenizerFast

    from dialogue.model.weights import ensure_converted, find_weights
    from dialogue.model.weights import sha256_file as weights_sha

    torch.set_num_threads(threads)
    directory = ensure_converted(None)
    tokenizer = PreTrainedTokenizerFast.from_pretrained(directory, local_files_only=True)
    model = AutoModelForCausalLM.from_pretrained(
        directory, local_files_only=True, dtype=torch.float32
    )
    return model, tokenizer, weights_sha(find_weights())


def train(args: argparse.Namespace) -> dict[str, Any]:
    """One training run (see `_train`), with denormals flushed to zero while it lasts.

    LoRA's B matrices start at zero: their small updates are denormal floats for a while, and
    denormal arithmetic on CPU is many times slower. Flushing is processor state for the whole
    process (numpy and every other library see it), so it is switched off again afterwards.
    """
    import torch

    torch.set_flush_denormal(True)
    try:
        return _train(args)
    finally:
        torch.set_flush_denormal(False)


def _train(args: argparse.Namespace) -> dict[str, Any]:
    import torch
    from peft import (
        LoraConfig,
        get_peft_model,
        get_peft_model_state_dict,
        set_peft_model_state_dict,
    )
    from safetensors.torch import save_file

    started = time.perf_counter()
    torch.manual_seed(args.seed)
    rows = generate_corpus(args.rows, np.random.default_rng(args.seed))
    base, tokenizer, base_sha = load_base(args.threads)

    def encode(text: str) -> list[int]:
        return list(tokenizer(text, add_special_tokens=False)["input_ids"])

    data = examples(rows, encode)
    order = np.random.default_rng(args.seed + 1).permutation(len(data))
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
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - warmup) / (total_steps - warmup)))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, lr_at)
    work = Path(args.work_dir)
    work.mkdir(parents=True, exist_ok=True)
    ckpt = work / "checkpoint.pt"
    step, curve = 0, []
    if ckpt.is_file():
        state = torch.load(ckpt, weights_only=False)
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
        at = (step * args.batch) % len(data)
        idx = [int(order[(at + i) % len(data)]) for i in range(args.batch)]
        loss = _batch_loss(model, [data[i] for i in idx], pad_id)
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
            rate = args.log_every / (time.perf_counter() - tick)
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
    manifest: dict[str, Any] = {
        "base_weights_sha256": base_sha,
        "corpus_sha256": corpus_hash(rows),
        "corpus_rows": len(rows),
        "examples": len(data),
        "checks": sum(len(ex.marks) for ex in data),
        "seed": args.seed,
        "steps": step,
        "schedule_steps": args.steps,
        "hyperparameters": {
            "rank": args.rank,
            "alpha": args.alpha,
            "scale": args.alpha / args.rank,
            "lr": args.lr,
            "batch": args.batch,
            "target_modules": list(TARGET_MODULES),
            "schedule": f"linear warmup 5%, cosine to 10% over {args.steps} steps",
            "dtype": "float32 weights, bfloat16 autocast",
        },
        "loss_curve": curve,
        "train_seconds": round(time.perf_counter() - started, 1),
        "threads": args.threads,
        "command": "clarify train-adapter " + " ".join(args.argv),
        "adapter_file": ADAPTER_FILE,
        "adapter_sha256": sha256_file(out / ADAPTER_FILE),
        "adapter_bytes": (out / ADAPTER_FILE).stat().st_size,
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    if ckpt.is_file() and not args.keep_checkpoint:
        ckpt.unlink()
    if args.dev_rows > 0:
        manifest = record_dev_score(out, args.dev_rows, args.seed, args.threads)
    return manifest


def dev_score(model: Any, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Exact-match accuracy of the model alone (`ModelParser`, lm-only) on corpus rows."""
    from collections import Counter

    from dialogue.parsing._model_parser import ModelParser
    from dialogue.parsing._output import expected_label

    parser = ModelParser(model, mode="lm-only")
    right: Counter[str] = Counter()
    total: Counter[str] = Counter()
    for row in rows:
        asked, context = row_inputs(row)
        parsed = parser.parse(row["answer"], asked, context)
        ok = expected_label(parsed.kind, parsed.value) == row["expected"]
        for key in ("all", f"kind:{asked.kind}", f"style:{row['style']}"):
            total[key] += 1
            right[key] += int(ok)
    return {k: round(right[k] / total[k], 4) for k in sorted(total)} | {"n": total["all"]}


def record_dev_score(out: Path, n: int, seed: int, threads: int) -> dict[str, Any]:
    """Score the adapter in `out` on `n` rows of the held-out dev concepts (never trained on)
    and record it in its manifest."""
    from dialogue.model.transformers_backend import load_model

    model = load_model(threads=threads, dtype="bfloat16", adapter=out)
    rows = generate_corpus(n, np.random.default_rng(seed + 1000), dev=True)
    manifest: dict[str, Any] = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8"))
    manifest["dev_score"] = dev_score(model, rows)
    manifest["dev_corpus"] = {
        "rows": n,
        "seed": seed + 1000,
        "concepts": "held out (corpus.is_dev_concept)",
        "sha256": corpus_hash(rows),
        "reader": "ModelParser lm-only, bfloat16",
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def build_arg_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="clarify train-adapter", description=__doc__)
    ap.add_argument("--rows", type=int, default=4800, help="corpus answers to draw")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument(
        "--stop-after",
        type=int,
        default=None,
        help="end the run at this step (the schedule stays planned over --steps)",
    )
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--rank", type=int, default=16)
    ap.add_argument("--alpha", type=int, default=32)
    ap.add_argument("--lr", type=float, default=4e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--checkpoint-every", type=int, default=25)
    ap.add_argument("--keep-checkpoint", action="store_true")
    ap.add_argument(
        "--dev-rows", type=int, default=200, help="dev-concept answers to score the adapter on"
    )
    ap.add_argument("--no-dev", dest="dev_rows", action="store_const", const=0)
    ap.add_argument(
        "--score-only", action="store_true", help="only (re)score the adapter in --out on dev"
    )
    ap.add_argument("--work-dir", default="runs/adapter")
    ap.add_argument("--out", default="dialogue/adapters/parser-lora")
    return ap


def main(argv: list[str] | None = None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    args = build_arg_parser().parse_args(raw)
    args.argv = raw
    if args.score_only:
        score = record_dev_score(Path(args.out), args.dev_rows, args.seed, args.threads)
        print(f"dev score: {score['dev_score']}")
        return 0
    manifest = train(args)
    print(
        f"adapter written to {args.out} ({manifest['adapter_bytes'] / 1e6:.1f} MB) in "
        f"{manifest['train_seconds']:.0f} s; final loss {manifest['loss_curve'][-1][1]}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
