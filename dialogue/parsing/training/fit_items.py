"""Fit the model parser's combination (grounding + the fine-tuned model's checks) on dev data.

The dev data are corpus answers over the held-out dev concepts only (`corpus.is_dev_concept`):
never the eval sets, never a concept the adapter was trained on. For every dev answer that
grounding does not decide alone (`grounding_decides`), the grounding and model log-probabilities
of every candidate are computed, and per question kind the four coefficients of `combine` are fit
by the same L2-regularised multinomial logistic regression as the few-shot stage's (`fit.py`).

    python -m dialogue.parsing.training.fit_items --rows 300 --seed 2000 \
        --out dialogue/adapters/parse_calibration_items.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dialogue.parsing.training.fit import FitRow, design_rows, fit_and_write


def main(argv: list[str] | None = None) -> int:
    from dialogue.model.transformers_backend import load_model, parser_adapter_dir
    from dialogue.parsing import ModelParser, candidates, grounding_decides
    from dialogue.parsing.training.adapter import row_inputs
    from dialogue.parsing.training.corpus import corpus_hash, generate_corpus

    ap = argparse.ArgumentParser(prog="python -m dialogue.parsing.training.fit_items")
    ap.add_argument("--rows", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--adapter", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    adapter = args.adapter or parser_adapter_dir()
    model = load_model(threads=args.threads, dtype="bfloat16", adapter=adapter)
    parser = ModelParser(model)
    dev = generate_corpus(args.rows, np.random.default_rng(args.seed), dev=True)
    rows: dict[str, list[FitRow]] = {"features": [], "confirm": [], "location": []}
    for row in dev:
        asked, context = row_inputs(row)
        g, lm = parser.features(row["answer"], asked, context)
        if grounding_decides(g):
            continue
        cands = candidates(asked)
        exp = row["expected"]
        target = (
            tuple(sorted(exp["features"]))
            if "features" in exp
            else exp.get("answer", exp.get("location"))
        )
        design = design_rows(g.log_probs, lm, cands)
        rows[asked.kind].append(FitRow(asked.kind, design, cands.index(target)))
    manifest = json.loads((adapter / "manifest.json").read_text(encoding="utf-8"))
    provenance = {
        "dev": f"corpus.generate_corpus({args.rows}, seed {args.seed}, dev=True)",
        "dev_sha256": corpus_hash(dev),
        "seed": str(args.seed),
        "steps": str(args.steps),
        "adapter_sha256": str(manifest["adapter_sha256"]),
        "model": model.name,
    }
    fitted = fit_and_write(rows, args.steps, 1.0, provenance, args.out)
    counts = {k: len(v) for k, v in rows.items()}
    print(f"fit on {json.dumps(counts)} dev answers: {fitted}; written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
