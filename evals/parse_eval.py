"""`clarify eval parse`: run an answer parser over a JSONL file of cases and report.

    python -m evals.parse_eval --dataset evals/datasets/handwritten.jsonl --out runs/parse \
        [--parser lm|lm-only|few-shot|few-shot-only|grounded|substring|zero-shot] \
        [--fail-under 0.95]

`lm` is grounding with the fine-tuned model's checks on every answer (`ModelParser`, the parser
adapter merged into SmolLM2), `lm-only` that model alone; `few-shot` and `few-shot-only` are the
earlier few-shot stage (`LMParser`) with grounding, or alone.

Writes to the output folder: `report.json` (exact-match accuracy overall, by question kind and by
domain; per-feature precision/recall/F1; the confusion of parsed against expected labels;
latency p50/p95 in ms; mean log-probability of the expected reading; accuracy by case category;
and, for a parser other than grounding, how many outcomes it changes, fixes and breaks against
grounding alone), `errors.jsonl` (one line
per miss) and `confusion.png`. Exits 1 when accuracy is below --fail-under, 2 on bad input.

Each case's question is prepared before its answer is timed (`prepare`, untimed and reported
apart), as the service prepares a question while the person answers; `--no-prepare` times the
parse as the first sight of the question.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dialogue.model import DTYPES, Dtype
from dialogue.parsing import (
    AnswerParser,
    AskFeatures,
    CandidateValue,
    GroundedParser,
    Grounding,
    ParsedAnswer,
    expected_label,
    ground,
    make_parsed,
)
from dialogue.parsing.cases import EvalCase, EvalCaseError, load_cases

PARSERS = ("lm", "lm-only", "few-shot", "few-shot-only", "grounded", "substring", "zero-shot")


def make_parser(
    name: str,
    threads: int = 2,
    dtype: Dtype = "auto",
    adapter: Path | None = None,
) -> AnswerParser:
    if name == "grounded":
        return GroundedParser()
    if name == "substring":
        from evals.baselines import SubstringParser

        return SubstringParser()
    from dialogue.model.torch_backend import load_model, parser_adapter_dir

    if name in ("lm", "lm-only"):
        from dialogue.parsing import ModelParser, check_adapter_prompts

        folder = adapter or parser_adapter_dir()
        form = check_adapter_prompts(folder)
        tuned = load_model(threads=threads, dtype=dtype, adapter=folder)
        return ModelParser(
            tuned,
            mode="combined" if name == "lm" else "lm-only",
            check_form=form,
        )
    model = load_model(threads=threads, dtype=dtype)
    if name == "zero-shot":
        from evals.baselines import ZeroShotParser

        return ZeroShotParser(model)
    from dialogue.parsing import LMParser

    parser = LMParser(model, mode="combined" if name == "few-shot" else "lm-only")
    parser.name = name
    return parser


def _label_text(label: dict[str, Any]) -> str:
    if "features" in label:
        return "features:" + ("+".join(label["features"]) or "none")
    if "answer" in label:
        return "answer:" + str(label["answer"])
    if "location" in label:
        return "location:" + str(label["location"])
    return "unclear"


def percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return 0.0
    k = (len(ordered) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (k - lo)


def _prob_of(parsed: ParsedAnswer, expected: dict[str, Any]) -> float:
    value: CandidateValue
    if "features" in expected:
        value = tuple(sorted(expected["features"]))
    elif "answer" in expected:
        value = expected["answer"]
    elif "location" in expected:
        value = expected["location"]
    else:
        value = None
    return parsed.probability(value)


def _consults_model(parser: AnswerParser, grounding: Grounding) -> bool:
    """Whether `parser` asked its model about an answer grounding read as `grounding` (the
    parsers that have a model say when)."""
    needs_model = getattr(parser, "needs_model", None)
    if needs_model is None:
        return False
    if getattr(parser, "mode", "combined") == "lm-only":
        return True
    return bool(needs_model(grounding))


def evaluate(
    cases: Sequence[EvalCase], parser: AnswerParser, progress: bool = True, prepare: bool = True
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run `parser` over `cases`: (report, errors). With `prepare`, a parser that can prepare a
    question (`ModelParser.prepare`) does so before each answer is timed, as the service does
    while the person answers; that time is reported on its own."""
    from tqdm import tqdm

    prepare_question = getattr(parser, "prepare", None) if prepare else None
    prepare_latencies: list[float] = []
    latencies: list[float] = []
    model_latencies: list[float] = []  # of the parses that consulted the model
    correct: Counter[str] = Counter()
    totals: Counter[str] = Counter()
    confusion: dict[str, Counter[str]] = defaultdict(Counter)
    feature_counts: dict[str, Counter[str]] = defaultdict(Counter)
    errors: list[dict[str, Any]] = []
    log_probs: list[float] = []
    against_grounding = parser.name != "grounded"
    against: Counter[str] = Counter()
    for case in tqdm(cases, desc=f"parse ({parser.name})", file=sys.stderr, disable=not progress):
        if prepare_question is not None:
            start = time.perf_counter()
            prepare_question(case.asked, case.context)
            prepare_latencies.append((time.perf_counter() - start) * 1000)
        start = time.perf_counter()
        parsed = parser.parse(case.answer, case.asked, case.context)
        latencies.append((time.perf_counter() - start) * 1000)
        # Grounding's own reading, once (outside the timing): the baseline, and what decides
        # whether the parser asked its model.
        grounding = ground(case.answer, case.asked, case.context)
        if _consults_model(parser, grounding):
            model_latencies.append(latencies[-1])
        predicted = expected_label(parsed.kind, parsed.value)
        ok = predicted == case.expected
        log_probs.append(math.log(_prob_of(parsed, case.expected)))
        if against_grounding:
            base = make_parsed(case.asked, grounding.probs)  # what GroundedParser reads
            base_ok = expected_label(base.kind, base.value) == case.expected
            against["changed"] += int(base.value != parsed.value)
            against["fixed"] += int(ok and not base_ok)
            against["broken"] += int(base_ok and not ok)
            against["grounded_correct"] += int(base_ok)
        keys = ["all", f"kind:{case.asked.kind}", f"domain:{case.domain}"]
        if case.category is not None:
            keys.append(f"category:{case.category}")
        for key in keys:
            totals[key] += 1
            correct[key] += int(ok)
        confusion[_label_text(case.expected)][_label_text(predicted)] += 1
        if isinstance(case.asked, AskFeatures):
            exp = set(case.expected.get("features", ()))
            got = set(predicted.get("features", ()))
            for f in case.asked.features:
                counts = feature_counts[f]
                counts["tp"] += int(f in exp and f in got)
                counts["fp"] += int(f not in exp and f in got)
                counts["fn"] += int(f in exp and f not in got)
        if not ok:
            top = sorted(parsed.probabilities, key=lambda vp: -vp[1])[:3]
            errors.append(
                {
                    "id": case.id,
                    "domain": case.domain,
                    "kind": case.asked.kind,
                    "answer": case.answer,
                    "expected": case.expected,
                    "parsed": predicted,
                    "probability": round(max(p for _, p in parsed.probabilities), 4),
                    "top": [
                        [_label_text(expected_label(parsed.kind, v)), round(p, 4)] for v, p in top
                    ],
                }
            )
    per_feature: dict[str, dict[str, float]] = {}
    for f, c in sorted(feature_counts.items()):
        precision = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else 0.0
        recall = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        per_feature[f] = {
            "precision": round(precision, 4),
            "recall": round(recall, 4),
            "f1": round(f1, 4),
            "support": c["tp"] + c["fn"],
        }

    def acc(prefix: str) -> dict[str, float]:
        return {
            k[len(prefix) :]: round(correct[k] / totals[k], 4)
            for k in sorted(totals)
            if k.startswith(prefix)
        }

    report = {
        "parser": parser.name,
        "n": totals["all"],
        "accuracy": round(correct["all"] / totals["all"], 4) if totals["all"] else 0.0,
        "accuracy_by_kind": acc("kind:"),
        "accuracy_by_domain": acc("domain:"),
        "accuracy_by_category": acc("category:"),
        "per_feature": per_feature,
        "confusion": {e: dict(sorted(p.items())) for e, p in sorted(confusion.items())},
        "latency_ms": {
            "p50": round(percentile(latencies, 0.5), 2),
            "p95": round(percentile(latencies, 0.95), 2),
            "mean": round(sum(latencies) / len(latencies), 2),
        },
        "latency_model_ms": {
            "n": len(model_latencies),
            "p50": round(percentile(model_latencies, 0.5), 2) if model_latencies else None,
            "p95": round(percentile(model_latencies, 0.95), 2) if model_latencies else None,
        },
        "prepared": prepare_question is not None,
        "latency_prepare_ms": {
            "p50": round(percentile(prepare_latencies, 0.5), 2) if prepare_latencies else None,
            "p95": round(percentile(prepare_latencies, 0.95), 2) if prepare_latencies else None,
        },
        "mean_log_prob_expected": round(sum(log_probs) / len(log_probs), 4),
    }
    if against_grounding:
        report["against_grounding"] = dict(against)
    return report, errors


def plot_confusion(confusion: dict[str, dict[str, int]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = sorted(set(confusion) | {p for row in confusion.values() for p in row})
    index = {label: i for i, label in enumerate(labels)}
    grid = [[0] * len(labels) for _ in labels]
    for exp, row in confusion.items():
        for pred, count in row.items():
            grid[index[exp]][index[pred]] = count
    size = max(6.0, 0.28 * len(labels) + 3)
    fig, ax = plt.subplots(figsize=(size, size))
    ax.imshow(grid, cmap="Blues")
    ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=6)
    ax.set_yticks(range(len(labels)), labels, fontsize=6)
    ax.set_xlabel("parsed")
    ax.set_ylabel("expected")
    ax.set_title(title)
    for i, row_values in enumerate(grid):
        for j, count in enumerate(row_values):
            if count:
                ax.text(j, i, str(count), ha="center", va="center", fontsize=5)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_arg_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="clarify eval parse",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--dataset", type=Path, required=True, help="JSONL file of cases")
    ap.add_argument("--out", type=Path, required=True, help="folder for the report")
    ap.add_argument("--parser", choices=PARSERS, default="lm")
    ap.add_argument(
        "--fail-under", type=float, default=None, help="exit 1 when accuracy is below this (0..1)"
    )
    ap.add_argument(
        "--domain-dir",
        type=Path,
        action="append",
        default=[],
        help="folder of extra domain JSON files (repeatable)",
    )
    ap.add_argument(
        "--sample",
        type=int,
        default=None,
        help="evaluate an evenly spaced subsample of this many cases",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--dtype",
        choices=DTYPES,
        default="auto",
        help="the model's weights: auto (as the service) is bfloat16 where this CPU runs it fast",
    )
    ap.add_argument(
        "--adapter",
        type=Path,
        default=None,
        help="the parser adapter's folder for --parser lm|lm-only (default: the shipped one)",
    )
    ap.add_argument(
        "--no-prepare",
        action="store_true",
        help="do not prepare each question before timing its answer (the service does, while "
        "the person answers): the parse then runs the whole prompt",
    )
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv: list[str] | None = None, parser: AnswerParser | None = None) -> int:
    """Run the eval; `parser` overrides --parser (tests pass one built on a fake model)."""
    args = build_arg_parser().parse_args(argv)
    if args.fail_under is not None and not 0 <= args.fail_under <= 1:
        print(f"--fail-under must lie in [0, 1], got {args.fail_under}", file=sys.stderr)
        return 2
    try:
        cases = load_cases(args.dataset, args.domain_dir)
    except EvalCaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.sample is not None and 0 < args.sample < len(cases):
        step = len(cases) / args.sample
        cases = [cases[int(i * step)] for i in range(args.sample)]
    chosen = (
        parser
        if parser is not None
        else make_parser(args.parser, args.threads, args.dtype, args.adapter)
    )
    report, errors = evaluate(
        cases, chosen, progress=not args.no_progress, prepare=not args.no_prepare
    )
    report["dataset"] = str(args.dataset)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    with (args.out / "errors.jsonl").open("w", encoding="utf-8") as fh:
        for err in errors:
            fh.write(json.dumps(err) + "\n")
    plot_confusion(
        report["confusion"],
        args.out / "confusion.png",
        f"{chosen.name} on {args.dataset.name}: {report['accuracy']:.1%}",
    )
    lat = report["latency_ms"]
    print(
        f"{chosen.name}: accuracy {report['accuracy']:.1%} on {report['n']} cases "
        f"({', '.join(f'{k} {v:.1%}' for k, v in report['accuracy_by_kind'].items())}); "
        f"latency p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms; report in {args.out}"
    )
    if report["latency_model_ms"]["n"]:
        ml = report["latency_model_ms"]
        print(
            f"  the {ml['n']} parses that asked the model: p50 {ml['p50']} ms, p95 {ml['p95']} ms"
        )
    if report["latency_prepare_ms"]["p50"] is not None:
        pl = report["latency_prepare_ms"]
        print(f"  preparing each question beforehand: p50 {pl['p50']} ms, p95 {pl['p95']} ms")
    if args.fail_under is not None and report["accuracy"] < args.fail_under:
        print(
            f"accuracy {report['accuracy']:.4f} is below --fail-under {args.fail_under}",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
