"""Fit the model parser's combination (grounding + the fine-tuned model's checks) on dev data.

Two kinds of dev answer, never an eval set and never a concept the adapter was trained on:

- corpus answers over the held-out dev concepts (`corpus.is_dev_concept`), where grounding
  knows no word of the concept and the model has to carry the reading;
- templated answers over the shipped domains and two made-up ones (`synth.generate`), where
  grounding knows the domain's own names, values and labels.

For every answer that grounding does not decide alone (`grounding_decides`), the grounding and
model log-probabilities of every candidate are computed once. Then for each gate in `GATES` the
model is consulted only where grounding found no evidence or its best reading is below the gate,
the four coefficients of `combine` are fit per question kind on those answers (the regression
of `fit.py`), and the gate whose parser reads the most dev answers right is kept, with the
coefficients fit for it. Each gate is tried twice: as it is, and with every answer grounding
flags as involved (double negations, self-corrections, complements) sent to the model as well
(`Calibration.involved`). The sweep is recorded in the calibration's provenance.

    python -m dialogue.parsing.training.fit_items --rows 300 --synth 600 --seed 2000 \
        --out dialogue/adapters/parse_calibration_items.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dialogue.parsing._grounding import Grounding
from dialogue.parsing._model_parser import asks_model
from dialogue.parsing.training.fit import (
    FitRow,
    design_rows,
    fit_coefficients,
    write_calibration,
)

GATES = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)


@dataclass(frozen=True, slots=True)
class DevAnswer:
    """One dev answer, read once: grounding's reading, and the combination's design rows and
    target (`fit`) unless grounding decides it alone."""

    grounding: Grounding
    fit: FitRow | None
    target: int

    def consults_model(self, gate: float, involved: bool = False) -> bool:
        """Whether the parser asks the model: `asks_model`, as `ModelParser.needs_model`."""
        return self.fit is not None and asks_model(self.grounding, gate, involved)


def gated_accuracy(
    answers: list[DevAnswer],
    gate: float,
    fitted: dict[str, tuple[float, float, float, float]],
    involved: bool = False,
) -> float:
    """The share of dev answers read right: combined where the gate consults the model."""
    right = 0
    for a in answers:
        if a.fit is not None and a.consults_model(gate, involved):
            scores = np.array(a.fit.design) @ np.array(fitted[a.fit.kind])
        else:
            scores = np.array(a.grounding.log_probs)
        right += int(int(np.argmax(scores)) == a.target)
    return right / max(len(answers), 1)


def _target(expected: dict[str, Any]) -> object:
    """The candidate a labelled answer names: a sorted feature tuple, a yes/no/unsure word, a
    location id, or None for unclear."""
    if "features" in expected:
        return tuple(sorted(expected["features"]))
    return expected.get("answer", expected.get("location"))


def main(argv: list[str] | None = None) -> int:
    from dialogue.model.transformers_backend import load_model, parser_adapter_dir
    from dialogue.parsing import candidates, ground, grounding_decides, item_log_probs
    from dialogue.parsing.cases import load_cases
    from dialogue.parsing.training import synth
    from dialogue.parsing.training.adapter import row_inputs
    from dialogue.parsing.training.corpus import corpus_hash, generate_corpus

    ap = argparse.ArgumentParser(prog="python -m dialogue.parsing.training.fit_items")
    ap.add_argument("--rows", type=int, default=300, help="dev-concept corpus answers")
    ap.add_argument("--synth", type=int, default=600, help="templated answers (synth.py)")
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--adapter", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    adapter = args.adapter or parser_adapter_dir()
    model = load_model(threads=args.threads, dtype="bfloat16", adapter=adapter)
    inputs: list[tuple[Any, Any, str, object]] = []
    dev = generate_corpus(args.rows, np.random.default_rng(args.seed), dev=True)
    for row in dev:
        asked, context = row_inputs(row)
        inputs.append((asked, context, row["answer"], _target(row["expected"])))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "synth.jsonl"
        synth.main(["--n", str(args.synth), "--seed", str(args.seed), "--out", str(path)])
        synth_sha = synth.rows_hash([json.loads(line) for line in path.read_text().splitlines()])
        for case in load_cases(path, [Path(tmp) / "domains"]):
            inputs.append((case.asked, case.context, case.answer, _target(case.expected)))
    answers: list[DevAnswer] = []
    for asked, context, text, target in inputs:
        cands = candidates(asked)
        g = ground(text, asked, context)
        fit = None
        if not grounding_decides(g):  # the model reads only what grounding does not decide
            lm = item_log_probs(model, text, asked, context)
            fit = FitRow(asked.kind, design_rows(g.log_probs, lm, cands), cands.index(target))
        answers.append(DevAnswer(g, fit, cands.index(target)))
    sweep: dict[str, float] = {}
    best: tuple[float, float, bool, dict[str, list[FitRow]], dict[str, Any]] | None = None
    for involved in (False, True):
        for gate in GATES:
            rows: dict[str, list[FitRow]] = {"features": [], "confirm": [], "location": []}
            for answer in answers:
                if answer.fit is not None and answer.consults_model(gate, involved):
                    rows[answer.fit.kind].append(answer.fit)
            fitted = {kind: fit_coefficients(r, steps=args.steps) for kind, r in rows.items()}
            accuracy = gated_accuracy(answers, gate, fitted, involved)
            label = f"{gate:g}" + (" +involved" if involved else "")
            sweep[label] = round(accuracy, 4)
            n_fit = sum(map(len, rows.values()))
            print(f"gate {label}: dev accuracy {accuracy:.4f} ({n_fit} fit)")
            if best is None or accuracy > best[0]:
                best = (accuracy, gate, involved, rows, fitted)
    assert best is not None
    _, gate, involved, rows, fitted = best
    manifest = json.loads((adapter / "manifest.json").read_text(encoding="utf-8"))
    provenance = {
        "dev": f"corpus.generate_corpus({args.rows}, seed {args.seed}, dev=True) and "
        f"synth.generate({args.synth}, seed {args.seed})",
        "dev_sha256": corpus_hash(dev),
        "synth_sha256": synth_sha,
        "seed": str(args.seed),
        "steps": str(args.steps),
        "adapter_sha256": str(manifest["adapter_sha256"]),
        "model": model.name,
        "gate_sweep": json.dumps(sweep),
    }
    write_calibration(fitted, rows, gate, provenance, args.out, involved)
    counts = {k: len(v) for k, v in rows.items()}
    print(
        f"gate {gate:g}, involved answers to the model: {involved}, fit on "
        f"{json.dumps(counts)}: {fitted}; written to {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
