"""Fit the model parser's combination (grounding + the fine-tuned model's checks) on dev data.

Two kinds of dev answer, never an eval set and never a concept the adapter was trained on:

- corpus answers over the held-out dev concepts (`corpus.is_dev_concept`), where grounding
  knows no word of the concept and the model has to carry the reading;
- templated answers over the shipped domains and two made-up ones (`synth.generate`), where
  grounding knows the domain's own names, values and labels.

For every answer that grounding does not decide alone (`grounding_decides`), the grounding and
model log-probabilities of every candidate are computed once. Then every setting is tried:

- each gate in `GATES`: the model is consulted only where grounding found no evidence or its
  best reading is below the gate;
- with and without every answer grounding flags as involved (double negations,
  self-corrections, complements) sent to the model as well (`Calibration.involved`);
- with one set of coefficients per question kind, or with coefficients of their own for the
  answers of a route (`Calibration.routes`: involved answers, and feature questions whose
  features the lexicon does not know) where the route has `MIN_ROUTE_ROWS` answers.

The four coefficients of `combine` are fit by the regression of `fit.py`. Settings are compared
by two-fold cross-validated accuracy on the dev answers (a setting with more coefficients must
read answers it was not fit on better), and the best is refit on all of them. The sweep is
recorded in the calibration's provenance.

    python -m dialogue.parsing.training.fit_items --rows 300 --synth 600 --seed 2000 \
        --out dialogue/adapters/parse_calibration_items.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from dialogue.model import DTYPES, MANIFEST_FILE
from dialogue.parsing._asked import Kind
from dialogue.parsing._calibration import Calibration, route_of
from dialogue.parsing._grounding import Grounding
from dialogue.parsing._model_parser import asks_model
from dialogue.parsing.training.fit import (
    FitRow,
    design_rows,
    fit_coefficients,
    write_calibration,
)

GATES = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)
# A route gets coefficients of its own for a kind only with this many dev answers to fit them on.
MIN_ROUTE_ROWS = 20
Fitted = dict[tuple[str, str], tuple[float, float, float, float]]  # (route, kind) -> coefficients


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

    @property
    def route(self) -> str:
        return route_of(self.grounding.flags)


@dataclass(frozen=True, slots=True)
class Setting:
    """One setting the sweep tries: the gate, whether involved answers always go to the model,
    and whether routes get coefficients of their own."""

    gate: float
    involved: bool
    routed: bool

    @property
    def label(self) -> str:
        return (
            f"{self.gate:g}"
            + (" +involved" if self.involved else "")
            + (" +routes" if self.routed else "")
        )


def fit_setting(answers: list[DevAnswer], setting: Setting, steps: int) -> Fitted:
    """Coefficients per (route, kind) fit on the answers the setting sends to the model; the
    route "" (every answer of the kind without coefficients of its own) is always fit."""
    groups: dict[tuple[str, str], list[FitRow]] = {}
    for a in answers:
        if a.fit is not None and a.consults_model(setting.gate, setting.involved):
            route = a.route if setting.routed else ""
            groups.setdefault((route, a.fit.kind), []).append(a.fit)
    base: dict[str, list[FitRow]] = {"features": [], "confirm": [], "location": []}
    own: dict[tuple[str, str], list[FitRow]] = {}
    for (route, kind), rows in groups.items():
        if route and len(rows) >= MIN_ROUTE_ROWS:
            own[(route, kind)] = rows
        else:
            base[kind].extend(rows)
    fitted: Fitted = {("", k): fit_coefficients(r, steps=steps) for k, r in base.items()}
    for key, rows in own.items():
        fitted[key] = fit_coefficients(rows, steps=steps)
    return fitted


def calibration_of(fitted: Fitted, setting: Setting) -> Calibration:
    """The calibration a setting's fit stands for: what the service would load."""
    routes = tuple(
        (route, cast(Kind, kind), w) for (route, kind), w in sorted(fitted.items()) if route
    )
    return Calibration(
        fitted[("", "features")],
        fitted[("", "confirm")],
        fitted[("", "location")],
        setting.gate,
        (),
        setting.involved,
        routes,
    )


def gated_accuracy(answers: list[DevAnswer], calibration: Calibration) -> float:
    """The share of dev answers read right as `ModelParser` reads them with `calibration`: by
    grounding alone, or combined with the coefficients `Calibration.for_answer` picks."""
    right = 0
    for a in answers:
        if a.fit is not None and a.consults_model(calibration.gate, calibration.involved):
            w = calibration.for_answer(a.fit.kind, a.grounding.flags)
            scores = np.array(a.fit.design) @ np.array(w)
        else:
            scores = np.array(a.grounding.log_probs)
        right += int(int(np.argmax(scores)) == a.target)
    return right / max(len(answers), 1)


def cross_validated(answers: list[DevAnswer], setting: Setting, steps: int) -> float:
    """Two-fold accuracy: fit on every other answer, score the rest, and the other way round,
    so that a setting with more coefficients does not win by fitting its own scoring answers."""
    halves = (answers[0::2], answers[1::2])
    right = 0.0
    for train, test in (halves, halves[::-1]):
        fitted = fit_setting(train, setting, steps)
        right += gated_accuracy(test, calibration_of(fitted, setting)) * len(test)
    return right / max(len(answers), 1)


def _target(expected: dict[str, Any]) -> object:
    """The candidate a labelled answer names: a sorted feature tuple, a yes/no/unsure word, a
    location id, or None for unclear."""
    if "features" in expected:
        return tuple(sorted(expected["features"]))
    return expected.get("answer", expected.get("location"))


def main(argv: list[str] | None = None) -> int:
    from dialogue.model.torch_backend import load_model, parser_adapter_dir
    from dialogue.parsing import (
        candidates,
        check_adapter_prompts,
        ground,
        grounding_decides,
        item_log_probs,
    )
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
    # The shipped fit read the model in bfloat16 (its provenance names the model and precision):
    # `--dtype bfloat16` reproduces it on any CPU, slowly where bfloat16 is slow.
    ap.add_argument("--dtype", choices=DTYPES, default="auto")
    ap.add_argument("--adapter", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    adapter = args.adapter or parser_adapter_dir()
    form = check_adapter_prompts(adapter)
    model = load_model(threads=args.threads, dtype=args.dtype, adapter=adapter)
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
            lm = item_log_probs(model, text, asked, context, form)
            fit = FitRow(asked.kind, design_rows(g.log_probs, lm, cands), cands.index(target))
        answers.append(DevAnswer(g, fit, cands.index(target)))
    sweep: dict[str, float] = {}
    best: tuple[float, Setting] | None = None
    for routed in (False, True):
        for involved in (False, True):
            for gate in GATES:
                setting = Setting(gate, involved, routed)
                accuracy = cross_validated(answers, setting, args.steps)
                sweep[setting.label] = round(accuracy, 4)
                print(f"{setting.label}: two-fold dev accuracy {accuracy:.4f}")
                if best is None or accuracy > best[0]:
                    best = (accuracy, setting)
    assert best is not None
    setting = best[1]
    fitted = fit_setting(answers, setting, args.steps)
    calibration = calibration_of(fitted, setting)
    rows: dict[str, list[FitRow]] = {"features": [], "confirm": [], "location": []}
    for answer in answers:
        if answer.fit is not None and answer.consults_model(setting.gate, setting.involved):
            rows[answer.fit.kind].append(answer.fit)
    manifest = json.loads((adapter / MANIFEST_FILE).read_text(encoding="utf-8"))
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
        "sweep_score": "two-fold cross-validated accuracy on the dev answers",
        "chosen": setting.label,
        "dev_accuracy_refit": str(round(gated_accuracy(answers, calibration), 4)),
    }
    base = {kind: calibration.for_kind(kind) for kind in ("features", "confirm", "location")}
    write_calibration(
        base, rows, setting.gate, provenance, args.out, setting.involved, calibration.routes
    )
    counts = {k: len(v) for k, v in rows.items()}
    print(f"chose {setting.label}, fit on {json.dumps(counts)}: {fitted}; written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
