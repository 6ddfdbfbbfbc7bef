"""Fit the parser's combination coefficients on synthetic dev answers (never on eval sets).

For every dev case the model is consulted on (`LMParser.needs_model`), the grounding and model
log-probabilities of every candidate are computed; per question kind, the four coefficients of
`dialogue.parsing.combine` are fit by maximum likelihood (multinomial logistic regression over
the candidates, L2-regularised towards (1, 0, 0, 0), plain gradient descent in numpy). The result
is written as JSON with its provenance: dev-file hash, seed, steps, case counts.

    python -m dialogue.parsing.training.fit --dev runs/synth-dev.jsonl --domain-dir runs/domains \
        --out dialogue/adapters/parse_calibration.json

(`clarify train-parser` draws the dev answers with `dialogue.parsing.training.synth` and runs this.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dialogue.parsing import Calibration, Kind

PRIOR = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True, slots=True)
class FitRow:
    """One dev case: per-candidate design rows (log P_ground, log P_lm, is_unclear, is_none)."""

    kind: Kind
    design: tuple[tuple[float, float, float, float], ...]
    target: int


def fit_coefficients(
    rows: Sequence[FitRow], steps: int = 2000, lr: float = 0.05, l2: float = 0.05
) -> tuple[float, float, float, float]:
    """Maximum-likelihood coefficients of softmax(design @ w) for the targets, L2 to PRIOR.

    Plain gradient descent from PRIOR; rows with the same number of candidates are stacked so
    that one step is a few array operations whatever the number of rows.
    """
    w = PRIOR.copy()
    if not rows:
        return (float(w[0]), float(w[1]), float(w[2]), float(w[3]))
    groups: dict[int, list[FitRow]] = {}
    for row in rows:
        groups.setdefault(len(row.design), []).append(row)
    stacked = []
    for same in groups.values():
        x = np.clip(np.array([r.design for r in same], dtype=float), -30.0, 30.0)
        chosen = x[np.arange(len(same)), [r.target for r in same]].sum(axis=0)
        stacked.append((x, chosen))
    for _ in range(steps):
        grad = l2 * (w - PRIOR)
        for x, chosen in stacked:
            z = x @ w
            z -= z.max(axis=1, keepdims=True)
            p = np.exp(z)
            p /= p.sum(axis=1, keepdims=True)
            grad += (np.einsum("nck,nc->k", x, p) - chosen) / len(rows)
        w -= lr * grad
    return (float(w[0]), float(w[1]), float(w[2]), float(w[3]))


def mean_log_likelihood(rows: Sequence[FitRow], w: Sequence[float]) -> float:
    total = 0.0
    for row in rows:
        z = np.array(row.design, dtype=float) @ np.array(w, dtype=float)
        z -= z.max()
        total += float(z[row.target] - math.log(float(np.exp(z).sum())))
    return total / max(len(rows), 1)


def design_rows(
    grounding: Sequence[float], lm: Sequence[float], cands: Sequence[object]
) -> tuple[tuple[float, float, float, float], ...]:
    """One answer's design matrix: per candidate (log P_ground, log P_lm, [unclear], [none])."""
    return tuple(
        (grounding[i], lm[i], float(c is None), float(c == ())) for i, c in enumerate(cands)
    )


def fit_and_write(
    rows: dict[str, list[FitRow]],
    steps: int,
    gate: float,
    provenance: dict[str, str],
    out: Path,
) -> dict[str, tuple[float, float, float, float]]:
    """Fit each kind's coefficients, record how (after `provenance`), write the calibration."""
    fitted = {kind: fit_coefficients(r, steps=steps) for kind, r in rows.items()}
    write_calibration(fitted, rows, gate, provenance, out)
    return fitted


def write_calibration(
    fitted: dict[str, tuple[float, float, float, float]],
    rows: dict[str, list[FitRow]],
    gate: float,
    provenance: dict[str, str],
    out: Path,
    involved: bool = False,
    routes: tuple[tuple[str, Kind, tuple[float, float, float, float]], ...] = (),
) -> None:
    """Write coefficients fit on `rows`, with how they were fit (after `provenance`)."""
    recorded = {
        **provenance,
        "cases_fit": json.dumps({k: len(v) for k, v in rows.items()}),
        "mean_log_likelihood": json.dumps(
            {k: round(mean_log_likelihood(v, fitted[k]), 4) for k, v in rows.items()}
        ),
        "method": "multinomial logistic regression, L2 towards (1, 0, 0, 0)",
    }
    calibration = Calibration(
        fitted["features"],
        fitted["confirm"],
        fitted["location"],
        gate,
        tuple(recorded.items()),
        involved,
        routes,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(calibration.to_json(), indent=2) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    from dialogue.model.torch_backend import load_model
    from dialogue.parsing import LMParser, candidates, ground, lm_log_probs
    from dialogue.parsing.cases import load_cases

    ap = argparse.ArgumentParser(
        prog="python -m dialogue.parsing.training.fit", description=__doc__
    )
    ap.add_argument("--dev", type=Path, required=True)
    ap.add_argument("--domain-dir", type=Path, action="append", default=[])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--gate", type=float, default=0.8)
    ap.add_argument("--seed", type=int, default=0, help="recorded: the dev file's generator seed")
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    cases = load_cases(args.dev, args.domain_dir)
    model = load_model(dtype="float32")
    gatekeeper = LMParser(model, Calibration(gate=args.gate))
    rows: dict[str, list[FitRow]] = {"features": [], "confirm": [], "location": []}
    for case in cases:
        g = ground(case.answer, case.asked, case.context)
        if not gatekeeper.needs_model(g):
            continue
        lm = lm_log_probs(model, case.answer, case.asked, case.context)
        cands = candidates(case.asked)
        exp = case.expected
        target_value = (
            tuple(sorted(exp["features"]))
            if "features" in exp
            else exp.get("answer", exp.get("location"))
        )
        design = design_rows(g.log_probs, lm, cands)
        rows[case.asked.kind].append(FitRow(case.asked.kind, design, cands.index(target_value)))
    provenance = {
        "dev_file": args.dev.name,
        "dev_sha256": hashlib.sha256(args.dev.read_bytes()).hexdigest(),
        "seed": str(args.seed),
        "steps": str(args.steps),
        "gate": str(args.gate),
        "model": model.name,
    }
    fit_and_write(rows, args.steps, args.gate, provenance, args.out)
    counts = {k: len(v) for k, v in rows.items()}
    print(f"fit on {json.dumps(counts)} gated dev cases; written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
