"""Fine-tune SmolLM2-135M-Instruct with LoRA (peft) on the corpus, as per-check yes/no replies.

    clarify train-adapter --rows 2400 --steps 400 --batch 16 --seed 0 \
        --work-dir runs/adapter --out dialogue/adapters/parser-lora

Each training example is prefix + prompt + one check (`dialogue.parsing._items`), tokenised the
way `TransformersModel.score` tokenises them, and the loss is the cross-entropy of the reply
token (" yes", " no" or " unsure") only. The base weights are loaded as the server loads them
(the float32 conversion of the same GGUF file); the LoRA weights train in float32 under bfloat16
autocast. Runs are seeded and checkpointed every `--checkpoint-every` steps in the work dir; a
run killed midway resumes from its last checkpoint when started again with the same arguments.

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
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing._asked import AskConfirm, Asked, AskFeatures, AskLocation, ParseContext
from dialogue.parsing._items import check_targets, item_prefix, item_prompt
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


def examples(rows: list[dict[str, Any]], encode: Any) -> list[tuple[list[int], int]]:
    """(input ids, target id) per check: the target is the reply's single token."""
    prefix_ids = encode(item_prefix())
    out: list[tuple[list[int], int]] = []
    for row in rows:
        asked, context = row_inputs(row)
        prompt = item_prompt(row["answer"], asked, context)
        for check, reply in check_targets(asked, row["expected"]):
            ids = encode(prompt + check.text + reply)
            out.append((prefix_ids + ids[:-1], ids[-1]))
    return out


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _batch_loss(model: Any, batch: list[tuple[list[int], int]], pad_id: int) -> Any:
    import torch

    width = max(len(ids) for ids, _ in batch)
    input_ids = torch.full((len(batch), width), pad_id, dtype=torch.long)
    mask = torch.zeros((len(batch), width), dtype=torch.long)
    for b, (ids, _) in enumerate(batch):
        input_ids[b, : len(ids)] = torch.tensor(ids)
        mask[b, : len(ids)] = 1
    last = torch.tensor([len(ids) - 1 for ids, _ in batch])
    targets = torch.tensor([t for _, t in batch])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        hidden = model.base_model.model.model(
            input_ids=input_ids, attention_mask=mask, use_cache=False
        )
        picked = hidden.last_hidden_state[torch.arange(len(batch)), last]
        logits = model.base_model.model.lm_head(picked).float()
    return torch.nn.functional.cross_entropy(logits, targets)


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
    while step < args.steps:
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
        if step % args.log_every == 0 or step == args.steps:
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
        "seed": args.seed,
        "steps": args.steps,
        "hyperparameters": {
            "rank": args.rank,
            "alpha": args.alpha,
            "scale": args.alpha / args.rank,
            "lr": args.lr,
            "batch": args.batch,
            "target_modules": list(TARGET_MODULES),
            "schedule": "linear warmup 5%, cosine to 10%",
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

    model = load_model(threads=threads, dtype="float32", adapter=out)
    rows = generate_corpus(n, np.random.default_rng(seed + 1000), dev=True)
    manifest: dict[str, Any] = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8"))
    manifest["dev_score"] = dev_score(model, rows)
    manifest["dev_corpus"] = {
        "rows": n,
        "seed": seed + 1000,
        "concepts": "held out (corpus.is_dev_concept)",
        "sha256": corpus_hash(rows),
        "reader": "ModelParser lm-only, float32",
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def build_arg_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="clarify train-adapter", description=__doc__)
    ap.add_argument("--rows", type=int, default=2400, help="corpus answers to draw")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--rank", type=int, default=16)
    ap.add_argument("--alpha", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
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
