"""Time to phrase a question with the real model, and how often the model's wording wins.

    python -m evals.bench_phrasing [--all] [--budget 0.9] [--candidates 4] [--base]
        [--out report.json]

Covers every question kind for every object of the shipped dishwasher, pantry and laundry
domains and of the four new domains in `evals/datasets/domains/` (which the phrasing adapter
never saw): the feature and location question, and (unless --all asks for every candidate
question) one state question and two hypothesis questions per object, picked by the object's
index so the sample is the same every run. The model is the one the service words with: the
base weights with the phrasing adapter merged (`--base` for the base weights alone, `--adapter
DIR` for another adapter). The prefix of each kind is cached by a warm-up call first, as a
running service would have it. Prints the median and 95th percentile time to phrase, the share
of questions phrased by the model and by the template, per kind and per domain, and the
commonest rejection rules.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dialogue.model import DTYPES
from dialogue.model.seam import LanguageModel
from dialogue.phrasing import PhrasedQuestion, phrase_question
from inference.domain import Domain, load_domain
from inference.evidence import Question
from inference.questions import QUESTION_KINDS, candidate_questions

SHIPPED = ("dishwasher", "pantry", "laundry")
NEW_DOMAINS_DIR = Path(__file__).resolve().parent / "datasets" / "domains"


def default_domains() -> list[str]:
    """The shipped domains, then the new ones (as file paths)."""
    return [*SHIPPED, *(str(p) for p in sorted(NEW_DOMAINS_DIR.glob("*.json")))]


def sample_questions(domain: Domain, every: bool = False) -> list[Question]:
    """Each kind for each object; all candidate questions when `every`."""
    out: list[Question] = []
    for index, obj in enumerate(domain.objects):
        questions = candidate_questions(domain, obj.name)
        if every:
            out.extend(questions)
            continue
        by_kind: dict[str, list[Question]] = {kind: [] for kind in QUESTION_KINDS}
        for question in questions:
            by_kind[question.kind].append(question)
        out += by_kind["feature"] + by_kind["location"]
        out.append(by_kind["state"][index % len(by_kind["state"])])
        hypotheses = by_kind["hypothesis"]
        out += [hypotheses[(index * 7 + k * 5) % len(hypotheses)] for k in range(2)]
    return out


def percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def run(
    model: LanguageModel,
    domains: Sequence[Domain],
    *,
    every: bool,
    budget: float,
    candidates: int,
    seed: int,
    temperature: float = 0.0,
) -> list[tuple[str, PhrasedQuestion]]:
    results: list[tuple[str, PhrasedQuestion]] = []
    for domain in domains:
        questions = sample_questions(domain, every)
        warmed: set[str] = set()
        for question in questions:  # fill the prefix cache, one call per kind
            if question.kind not in warmed:
                phrase_question(question, domain, model, num_candidates=1, time_budget_s=budget)
                warmed.add(question.kind)
        for index, question in enumerate(questions):
            results.append(
                (
                    domain.name,
                    phrase_question(
                        question,
                        domain,
                        model,
                        rng_seed=seed + index,
                        num_candidates=candidates,
                        time_budget_s=budget,
                        temperature=temperature,
                    ),
                )
            )
    return results


def report(results: Sequence[tuple[str, PhrasedQuestion]]) -> dict[str, Any]:
    def summary(rows: Sequence[PhrasedQuestion]) -> dict[str, Any]:
        times = [r.elapsed_s for r in rows]
        return {
            "n": len(rows),
            "median_s": statistics.median(times),
            "p95_s": percentile(times, 0.95),
            "max_s": max(times),
            "model_share": sum(r.path == "model" for r in rows) / len(rows),
        }

    rows = [r for _, r in results]
    rules = Counter(f.rule for r in rows for c in r.candidates for f in c.failures)
    candidates = [c for r in rows for c in r.candidates]
    return {
        "all": summary(rows),
        "by_kind": {
            kind: summary([r for r in rows if r.question.kind == kind])
            for kind in QUESTION_KINDS
            if any(r.question.kind == kind for r in rows)
        },
        "by_domain": {
            name: summary([r for d, r in results if d == name])
            for name in dict.fromkeys(d for d, _ in results)
        },
        "candidates": len(candidates),
        "valid_candidates": sum(c.valid for c in candidates),
        "rejections": dict(rules.most_common()),
        "examples": [
            {
                "domain": d,
                "kind": r.question.kind,
                "path": r.path,
                "text": r.text,
                "template": r.template,
                "reason": r.reason,
                "seconds": r.elapsed_s,
            }
            for d, r in results
        ],
    }


def print_report(data: dict[str, Any]) -> None:
    def line(label: str, s: dict[str, Any]) -> str:
        return (
            f"{label:<12} n={s['n']:<4} median {s['median_s']:.3f} s  p95 {s['p95_s']:.3f} s  "
            f"max {s['max_s']:.3f} s  model {s['model_share']:.0%}  "
            f"template {1 - s['model_share']:.0%}"
        )

    print(line("all", data["all"]))
    for kind, s in data["by_kind"].items():
        print(line(kind, s))
    for name, s in data["by_domain"].items():
        print(line(name, s))
    print(f"valid candidates: {data['valid_candidates']} of {data['candidates']}")
    print("rejections:", ", ".join(f"{k} {v}" for k, v in data["rejections"].items()) or "none")
    examples = data["examples"]
    # 20 spread over the run: every domain, and (the stride is no multiple of the questions per
    # object) every kind.
    picked = sorted({round(i * (len(examples) - 1) / 19) for i in range(20)}) if examples else []
    for example in (examples[i] for i in picked):
        print(f"  [{example['path']:<8}] {example['domain']:<16} {example['text']}")


def _load() -> str:
    """The 1-minute load average: timings on a shared CPU mean little without it."""
    try:
        return Path("/proc/loadavg").read_text(encoding="utf-8").split()[0]
    except OSError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--all", action="store_true", help="every candidate question")
    parser.add_argument(
        "--domains", nargs="+", default=None, help="names or files (default: shipped and new)"
    )
    parser.add_argument("--base", action="store_true", help="the base weights, no adapter")
    parser.add_argument("--adapter", type=Path, help="a phrasing adapter folder to merge")
    parser.add_argument("--budget", type=float, default=0.9, help="seconds per question")
    parser.add_argument("--candidates", type=int, default=1)
    parser.add_argument(
        "--temperature", type=float, default=0.0, help="0: greedy (with prompt lookup)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dtype", choices=DTYPES, default="auto")
    parser.add_argument("--quantize", action="store_true", help="int8 linear layers (float32)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (1 on a busy CPU)")
    parser.add_argument("--out", type=Path, help="write the JSON report here")
    args = parser.parse_args(argv)

    from dialogue.model.torch_backend import load_model, phrasing_adapter_dir

    adapter = None if args.base else (args.adapter or phrasing_adapter_dir())
    model = load_model(
        dtype=args.dtype, quantize=args.quantize, threads=args.threads, adapter=adapter
    )
    domains = [load_domain(name) for name in (args.domains or default_domains())]
    results = run(
        model,
        domains,
        every=args.all,
        budget=args.budget,
        candidates=args.candidates,
        seed=args.seed,
        temperature=args.temperature,
    )
    data = report(results)
    data["settings"] = {
        "model": model.name,
        "budget_s": args.budget,
        "candidates": args.candidates,
        "temperature": args.temperature,
        "seed": args.seed,
        "all": args.all,
    }
    print(
        f"{model.name}, {args.threads} threads, budget {args.budget} s, "
        f"{args.candidates} candidates at temperature {args.temperature:g}, "
        f"load average {_load()}"
    )
    print_report(data)
    if args.out is not None:
        args.out.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
