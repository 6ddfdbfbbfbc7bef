"""What preparing a question saves its reading, the two taking turns on the same answers.

    python -m evals.bench_prepare [--sets unseen handwritten adversarial hostile] [--threads 2]

For each eval set, every answer the shipped parser reads with the model (grounding does not
decide it alone) is read twice: once with its question prepared just before, as the service does
while the person answers (`ModelParser.prepare`, untimed), and once with nothing prepared
(`TorchModel.forget_prepared`). The order alternates from one answer to the next, so a
drift in the machine's speed falls on both alike. Prints, per set, the p50 and p95 of each, and
how many of the readings are the same.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dialogue.model.torch_backend import load_model, parser_adapter_dir
from dialogue.parsing import ModelParser, ParsedAnswer, ground
from dialogue.parsing.cases import EvalCase, load_cases
from evals.parse_eval import percentile

DATASETS = Path(__file__).resolve().parent / "datasets"
SETS = ("unseen", "handwritten", "adversarial", "hostile")


def timed_parse(parser: ModelParser, case: EvalCase) -> tuple[float, ParsedAnswer]:
    """(milliseconds, reading) of one parse."""
    started = time.perf_counter()
    parsed = parser.parse(case.answer, case.asked, case.context)
    return (time.perf_counter() - started) * 1000, parsed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evals.bench_prepare", description=__doc__)
    ap.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    model = load_model(adapter=parser_adapter_dir(), threads=args.threads)
    parser = ModelParser(model)
    print(f"{model.name}, {args.threads} threads")
    for name in args.sets:
        cases = load_cases(DATASETS / f"{name}.jsonl", [DATASETS / "domains"])
        asked = [c for c in cases if parser.needs_model(ground(c.answer, c.asked, c.context))]
        prepared: list[float] = []
        unprepared: list[float] = []
        same = 0
        for index, case in enumerate(asked):
            readings: list[ParsedAnswer] = []
            for with_prepare in (index % 2 == 0, index % 2 == 1):
                model.forget_prepared()
                if with_prepare:
                    parser.prepare(case.asked, case.context)
                ms, parsed = timed_parse(parser, case)
                (prepared if with_prepare else unprepared).append(ms)
                readings.append(parsed)
            same += int(readings[0].value == readings[1].value)
        if not asked:
            print(f"{name}: no answer asks the model")
            continue
        print(
            f"{name}: {len(asked)} answers read by the model; prepared p50 "
            f"{percentile(prepared, 0.5):.1f} ms, p95 {percentile(prepared, 0.95):.1f} ms; "
            f"unprepared p50 {percentile(unprepared, 0.5):.1f} ms, p95 "
            f"{percentile(unprepared, 0.95):.1f} ms; the same reading {same}/{len(asked)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
