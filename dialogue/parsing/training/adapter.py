"""Fine-tune SmolLM2-135M-Instruct with LoRA (peft) on the corpus, as per-check yes/no replies.

    clarify train-adapter --rows 4800 --steps 300 --batch 16 --lr 4e-4 --seed 0 --threads 1 \
        --work-dir runs/adapter --out dialogue/adapters/parser-lora

Each training example is one answer: prefix + prompt + all its check lines
(`dialogue.parsing._items`), tokenised the way `TorchModel.classify` tokenises them, and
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
import json
import time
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
from dialogue.model.training_forward import HiddenStates, hidden_states_at
from dialogue.parsing._asked import AskConfirm, Asked, AskFeatures, AskLocation, ParseContext
from dialogue.parsing._items import (
    CHECK_FORMS,
    CheckForm,
    check_adapter_prompts,
    check_segments,
    check_targets,
    checks,
    item_prefix,
    prompt_fingerprint,
)
from dialogue.parsing.training.corpus import RECIPES, corpus_hash, generate_corpus

# The recipe of the generator dev answers, whatever recipe an adapter was trained on: one
# yardstick for every adapter.
DEV_RECIPE = 1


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


def examples(rows: list[dict[str, Any]], encode: Any, form: CheckForm = "name") -> list[Example]:
    """One example per answer, its check lines in `form`. An unclear answer trains only its
    clarity check (`check_targets`); every check line is in its input all the same, as at parse
    time."""
    from dialogue.model.torch_backend import segment_ids

    prefix_ids = encode(item_prefix())
    reply_ids: dict[str, int] = {}
    out: list[Example] = []
    for row in rows:
        asked, context = row_inputs(row)
        segments, choices = check_segments(row["answer"], asked, context, form)
        ids, marks = segment_ids(encode, segments, choices)
        targets = dict(check_targets(asked, row["expected"], context, form))
        trained = []
        for check, mark in zip(checks(asked, context, form), marks, strict=True):
            if check not in targets:
                continue
            for r in check.replies:
                if r not in reply_ids:
                    (reply_ids[r],) = encode(r)
            options = tuple(reply_ids[r] for r in check.replies)
            trained.append((len(prefix_ids) + mark, options, check.replies.index(targets[check])))
        out.append(Example(tuple(prefix_ids + ids), tuple(trained)))
    return out


def marks(batch: list[Example]) -> list[list[int]]:
    """Where each example's loss is read: the last token of each trained check line."""
    return [[position for position, _, _ in ex.marks] for ex in batch]


def batch_loss(
    model: Any, batch: list[Example], pad_id: int, forward: HiddenStates = hidden_states_at
) -> Any:
    """Mean cross-entropy of the trained checks' replies, each over that check's replies only,
    read at the check line's last token; `forward` computes the hidden states there."""
    import torch

    with forward_precision():
        picked = forward(
            model.base_model.model.model,
            [ex.ids for ex in batch],
            marks(batch),
            pad_id,
        )
        logits = model.base_model.model.lm_head(picked).float()
    losses = []
    i = 0
    for ex in batch:
        for _, options, target in ex.marks:
            row = torch.log_softmax(logits[i, list(options)], dim=-1)
            losses.append(-row[target])
            i += 1
    return torch.stack(losses).mean()


def train(args: argparse.Namespace) -> dict[str, Any]:
    """One training run on `args.rows` corpus answers; writes the adapter and its manifest."""
    import torch

    started = time.perf_counter()
    torch.manual_seed(args.seed)
    rows = generate_corpus(args.rows, np.random.default_rng(args.seed), recipe=args.corpus_recipe)
    base, tokenizer, base_sha = load_base(args.threads)
    data = examples(rows, encoder(tokenizer), args.check_form)
    trained = train_lora(base, tokenizer, data, batch_loss, args)
    manifest = write_manifest(
        args,
        trained,
        program="train-adapter",
        base_sha=base_sha,
        started=started,
        data={
            "corpus_sha256": corpus_hash(rows),
            "corpus_recipe": args.corpus_recipe,
            "corpus_rows": len(rows),
            "examples": len(data),
            "checks": sum(len(ex.marks) for ex in data),
            "check_form": args.check_form,
            "prompt_sha256": prompt_fingerprint(args.check_form),
        },
    )
    if args.dev_rows > 0:
        manifest = record_dev_score(Path(args.out), args.dev_rows, args.seed, args.threads)
    return manifest


def dev_score(model: Any, rows: list[dict[str, Any]], form: CheckForm = "name") -> dict[str, Any]:
    """Exact-match accuracy of the model alone (`ModelParser`, lm-only, checks in `form`) on
    corpus rows."""
    from collections import Counter

    from dialogue.parsing._model_parser import ModelParser
    from dialogue.parsing._output import expected_label

    parser = ModelParser(model, mode="lm-only", check_form=form)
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
    and record it in its manifest; the rows are `DEV_RECIPE`'s."""
    from dialogue.model.torch_backend import load_model

    form = check_adapter_prompts(out)
    model = load_model(threads=threads, adapter=out)
    rows = generate_corpus(n, np.random.default_rng(seed + 1000), dev=True, recipe=DEV_RECIPE)
    manifest: dict[str, Any] = json.loads((out / MANIFEST_FILE).read_text(encoding="utf-8"))
    manifest["dev_score"] = dev_score(model, rows, form)
    manifest["dev_corpus"] = {
        "rows": n,
        "seed": seed + 1000,
        "concepts": "held out (corpus.is_dev_concept)",
        "recipe": DEV_RECIPE,
        "sha256": corpus_hash(rows),
        "reader": f"ModelParser lm-only, {resolve_dtype('auto')}",
    }
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


def build_arg_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="clarify train-adapter", description=__doc__)
    ap.add_argument("--rows", type=int, default=4800, help="corpus answers to draw")
    ap.add_argument(
        "--corpus-recipe",
        type=int,
        default=1,
        choices=sorted(RECIPES),
        help="how the corpus answers are written: "
        + "; ".join(f"{n}, {r.description}" for n, r in sorted(RECIPES.items())).replace("%", "%%"),
    )
    ap.add_argument(
        "--check-form",
        default="name",
        choices=CHECK_FORMS,
        help="how a feature's check line names it: 'name' (\"material mattered?\"), or "
        "'name-value', with the object's value (\"material (glass) mattered?\")",
    )
    add_training_arguments(
        ap,
        steps=300,
        batch=16,
        lr=4e-4,
        work_dir="runs/adapter",
        out="dialogue/adapters/parser-lora",
    )
    ap.add_argument(
        "--dev-rows", type=int, default=200, help="dev-concept answers to score the adapter on"
    )
    ap.add_argument("--no-dev", dest="dev_rows", action="store_const", const=0)
    return ap


def main(argv: list[str] | None = None) -> int:
    return run_training_cli(
        argv,
        build_arg_parser(),
        train,
        lambda args: record_dev_score(Path(args.out), args.dev_rows, args.seed, args.threads),
    )


if __name__ == "__main__":
    raise SystemExit(main())
