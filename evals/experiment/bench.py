"""CPU time of the experiment grid per turn and per episode, and the full grid's wall time.

    python -m evals.experiment.bench [--config evals/full-experiment.json] [--fraction 0.02]
        [--workers 2] [--profile out.prof]

Runs the config with every grid cut to `--fraction` of its episodes (at least one), in this
process, skipping grids that read answers with the language model (their time is the model's),
and prints the CPU time per turn and per episode of running the grid, of the statistics, and of
writing results.json and results.md. The estimate of the full config's wall time scales those
by its episodes: running the cells spreads over `--workers` (one core each); the statistics,
the files and the plots are the parent process's, one after the other.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import tempfile
import time
from pathlib import Path

from evals import experiment as ex


def _episodes_of(grid: ex.GridSpec) -> int:
    cells = len(grid.domains) * len(grid.people) * len(grid.answer_forms) * len(grid.policies)
    return cells * grid.episodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evals.experiment.bench")
    parser.add_argument("--config", type=Path, default=Path("evals/full-experiment.json"))
    parser.add_argument("--fraction", type=float, default=0.02, help="of each grid's episodes")
    parser.add_argument("--workers", type=int, default=2, help="workers of the estimate")
    parser.add_argument("--profile", type=Path, help="write a cProfile of the grid run here")
    args = parser.parse_args(argv)
    full = ex.load_config(args.config)
    kept = [g for g in full.grids if not any(f.parser == "lm" for f in g.answer_forms)]
    skipped = [g.name for g in full.grids if g not in kept]
    small = dataclasses.replace(
        full,
        grids=tuple(
            dataclasses.replace(g, episodes=max(1, round(g.episodes * args.fraction))) for g in kept
        ),
    )
    profile = cProfile.Profile() if args.profile else None
    start = time.process_time()
    if profile is not None:
        profile.enable()
    result = ex.run_experiment(small)
    if profile is not None:
        profile.disable()
        profile.dump_stats(args.profile)
    run = time.process_time() - start
    start = time.process_time()
    ex.aggregate(small, result["episodes"], result["scenarios"])
    statistics = time.process_time() - start
    with tempfile.TemporaryDirectory() as tmp:
        ex.write_plots(small, result["cells"], Path(tmp))  # loads matplotlib and its fonts
        start = time.process_time()
        ex.write_plots(small, result["cells"], Path(tmp))
        plots = time.process_time() - start
        start = time.process_time()
        ex.write_results(small, result, Path(tmp) / "all")  # the files, then the plots again
        files = max(0.0, time.process_time() - start - plots)
    episodes = len(result["episodes"])
    turns = sum(len(r["steps"]) for r in result["episodes"])
    cells = run - statistics
    print(f"config {args.config} at {args.fraction:g} of its episodes: {episodes} episodes,")
    print(f"{turns} turns, one process, CPU time (not run: {', '.join(skipped) or 'none'})")
    for what, seconds in (
        ("run the grid (cells + statistics)", run),
        ("  of which the cells", cells),
        ("  of which the statistics", statistics),
        ("write results.json + results.md", files),
    ):
        print(
            f"{what:<36}{1000 * seconds / turns:8.3f} ms/turn{1000 * seconds / episodes:9.2f} "
            f"ms/episode"
        )
    print(f"{'the plots':<36}{plots:8.2f} s")
    target = sum(_episodes_of(g) for g in kept)
    scale = target / episodes
    wall = (cells / args.workers + statistics + files) * scale + plots
    print(
        f"estimated wall time of the {target} episodes of {args.config} on {args.workers} "
        f"workers: {wall / 60:.1f} min ({cells * scale / args.workers / 60:.1f} min of cells)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
