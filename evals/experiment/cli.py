"""`clarify experiment` (and `python -m evals.experiment`): run a config, write the results."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .config import ConfigError
from .grid import run_experiment
from .report import write_results
from .schema import load_config


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clarify experiment",
        description="`clarify experiment`: asking versus not asking, measured over a grid of "
        "simulated people.",
    )
    parser.add_argument("--config", type=Path, required=True, help="experiment config (JSON)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--workers", type=int, default=1, help="worker processes (results do not depend on it)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if args.workers < 1:
        print(
            f"clarify experiment: error: --workers must be >= 1, got {args.workers}",
            file=sys.stderr,
        )
        return 2
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"clarify experiment: error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    try:
        result = run_experiment(config, workers=args.workers, progress=say)
    except ConfigError as exc:
        print(f"clarify experiment: error: {exc}", file=sys.stderr)
        return 2
    run_seconds = time.perf_counter() - start
    write_results(config, result, args.out)
    total = time.perf_counter() - start
    timing = {
        "config": str(args.config),
        "workers": args.workers,
        "run_seconds": round(run_seconds, 2),
        "total_seconds": round(total, 2),
        "episodes": len(result["episodes"]),
        "unit_seconds": result["unit_seconds"],
    }
    (args.out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n", encoding="utf-8")
    print(
        f"{len(result['episodes'])} episodes in {len(result['cells'])} cells, "
        f"{total:.1f} s; results in {args.out}"
    )
    return 0
