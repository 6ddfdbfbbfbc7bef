"""Fine-tune SmolLM2-135M-Instruct with LoRA to word questions: the phrasing adapter.

    clarify train-phrasing --rows 3200 --steps 200 --batch 16 --lr 4e-4 --seed 0 --threads 2 \
        --work-dir runs/phrasing --out dialogue/adapters/phrasing-lora

Each example is one corpus row (`corpus.py`): the short prompt the service sends for a
question, tokenised as `TorchModel.generate` tokenises it (prefix, then prompt), followed
by one natural wording. The loss is the cross-entropy of the wording's tokens only, the text
the model will sample. The loop, the checkpoints and the adapter file are shared with the
parser's adapter (`dialogue.model.lora`).

The output folder holds `adapter.safetensors` and `manifest.json`: base weights and corpus
sha256, seed, steps, hyperparameters, the loss curve, the dev score (the share of questions
over made-up domains, drawn with another seed, that the adapter words validly) and the command
to reproduce it.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.model import MANIFEST_FILE, resolve_dtype
from dialogue.model.lora import (
    add_training_arguments,
    encoder,
    forward_precision,
    load_base,
    run_training_cli,
    train_lora,
    write_manifest,
)
from dialogue.model.training_forward import hidden_states_at
from dialogue.phrasing.training.corpus import corpus_hash, generate_phrasing_corpus


@dataclass(frozen=True, slots=True)
class Example:
    """A prompt's and a wording's ids, and where the wording starts."""

    ids: tuple[int, ...]
    start: int


def examples(rows: list[dict[str, Any]], encode: Any) -> list[Example]:
    out = []
    for row in rows:
        prompt = encode(row["prefix"]) + encode(row["prompt"])
        out.append(Example(tuple(prompt + encode(row["target"])), len(prompt)))
    return out


def batch_loss(model: Any, batch: list[Example], pad_id: int) -> Any:
    """Mean cross-entropy of the wordings' tokens, each predicted from the position before it;
    the vocabulary projection is taken only at those positions."""
    import torch

    targets = [t for ex in batch for t in ex.ids[ex.start :]]
    with forward_precision():
        picked = hidden_states_at(
            model.base_model.model.model,
            [ex.ids for ex in batch],
            [range(ex.start - 1, len(ex.ids) - 1) for ex in batch],
            pad_id,
        )
        logits = model.base_model.model.lm_head(picked).float()
    return torch.nn.functional.cross_entropy(logits, torch.tensor(targets))


def train(args: argparse.Namespace) -> dict[str, Any]:
    """One training run on `args.rows` corpus rows; writes the adapter and its manifest."""
    import torch

    started = time.perf_counter()
    torch.manual_seed(args.seed)
    rows = generate_phrasing_corpus(args.rows, np.random.default_rng(args.seed))
    base, tokenizer, base_sha = load_base(args.threads)
    data = examples(rows, encoder(tokenizer))
    trained = train_lora(base, tokenizer, data, batch_loss, args)
    manifest = write_manifest(
        args,
        trained,
        program="train-phrasing",
        base_sha=base_sha,
        started=started,
        data={
            "task": "phrasing",
            "corpus_sha256": corpus_hash(rows),
            "corpus_rows": len(rows),
            "corpus_kinds": dict(Counter(r["kind"] for r in rows)),
            "target_tokens": sum(len(ex.ids) - ex.start for ex in data),
        },
    )
    if args.dev_questions > 0:
        manifest = record_dev_score(Path(args.out), args.dev_questions, args.seed, args.threads)
    return manifest


def dev_score(model: Any, n: int, seed: int) -> dict[str, Any]:
    """The share of `n` questions over made-up domains (drawn with `seed`) that `model` words
    validly, by kind: what `phrase_question` would show."""
    from dialogue.phrasing import phrase_question
    from dialogue.phrasing.training.corpus import sample_questions

    shown: Counter[str] = Counter()
    total: Counter[str] = Counter()
    for index, (question, domain) in enumerate(sample_questions(n, np.random.default_rng(seed))):
        phrased = phrase_question(question, domain, model, rng_seed=index, time_budget_s=5.0)
        for key in ("all", f"kind:{question.kind}"):
            total[key] += 1
            shown[key] += int(phrased.path == "model")
    return {k: round(shown[k] / total[k], 4) for k in sorted(total)} | {"n": total["all"]}


def record_dev_score(out: Path, n: int, seed: int, threads: int) -> dict[str, Any]:
    """Score the adapter in `out` on `n` dev questions and record it in its manifest."""
    from dialogue.model.torch_backend import load_model

    model = load_model(threads=threads, adapter=out)
    manifest: dict[str, Any] = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8"))
    manifest["dev_score"] = dev_score(model, n, seed + 1000)
    manifest["dev_questions"] = {
        "n": n,
        "seed": seed + 1000,
        "reader": f"phrase_question, 4 candidates, {resolve_dtype('auto')}, a 5 s budget",
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def build_arg_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="clarify train-phrasing", description=__doc__)
    ap.add_argument("--rows", type=int, default=3200, help="corpus questions to draw")
    add_training_arguments(
        ap,
        steps=200,
        batch=16,
        lr=4e-4,
        work_dir="runs/phrasing",
        out="dialogue/adapters/phrasing-lora",
    )
    ap.add_argument("--dev-questions", type=int, default=80, help="questions to score it on")
    ap.add_argument("--no-dev", dest="dev_questions", action="store_const", const=0)
    return ap


def main(argv: list[str] | None = None) -> int:
    return run_training_cli(
        argv,
        build_arg_parser(),
        train,
        lambda args: record_dev_score(Path(args.out), args.dev_questions, args.seed, args.threads),
    )


if __name__ == "__main__":
    raise SystemExit(main())
