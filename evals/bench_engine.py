"""Per-turn time of the belief engine: one correction plus ranking every candidate question.

    python -m evals.bench_engine [--turns N]

Prints the median and 95th percentile per turn for the seed-sized dishwasher (6 trees), 10^3 and
10^5 random explicit trees over the same features, and the `all-trees` dishwasher family.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import inference as inf
from inference.domain import Domain, ExplicitSpace, Leaf, Node, Split, Tree


def random_tree(
    domain: Domain, rng: np.random.Generator, depth: int, used: tuple[str, ...] = ()
) -> Node:
    free = [f for f in domain.features if f.name not in used]
    if depth == 0 or not free or rng.random() < 0.25:
        return Leaf(domain.location_ids[int(rng.integers(len(domain.locations)))])
    feature = free[int(rng.integers(len(free)))]
    chosen = [v for v in feature.values if rng.random() < 0.5]
    branches = tuple(
        (v, random_tree(domain, rng, depth - 1, (*used, feature.name))) for v in chosen
    )
    return Split(feature.name, branches, random_tree(domain, rng, depth - 1, (*used, feature.name)))


def random_trees(domain: Domain, n: int, seed: int = 0) -> Domain:
    rng = np.random.default_rng(seed)
    trees = tuple(Tree(f"random {i}", random_tree(domain, rng, 3)) for i in range(n))
    return domain.with_hypotheses(ExplicitSpace(trees))


def time_turns(domain: Domain, turns: int, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain)
    names = [o.name for o in domain.objects]
    locations = domain.location_ids
    times = []
    for turn in range(turns):
        obj = names[turn % len(names)]
        robot, human = rng.choice(len(locations), size=2, replace=False)
        start = time.perf_counter()
        belief = belief.observe(inf.Correction(obj, locations[robot], locations[human]))
        ranked = inf.rank_questions(belief, inf.candidate_questions(domain, obj, names))
        times.append(time.perf_counter() - start)
        if not ranked:
            raise RuntimeError("no candidate questions")
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--turns", type=int, default=200)
    args = parser.parse_args(argv)
    dishwasher = inf.load_domain("dishwasher")
    cases = [
        ("dishwasher, 6 explicit trees", dishwasher),
        ("dishwasher, 10^3 random explicit trees", random_trees(dishwasher, 1_000)),
        ("dishwasher, 10^5 random explicit trees", random_trees(dishwasher, 100_000)),
        (
            "dishwasher all-trees family (K=3, ~10^147 trees)",
            inf.load_domain("dishwasher-all-trees"),
        ),
    ]
    print(f"{'case':52s} {'median ms':>10s} {'p95 ms':>8s}  questions/turn")
    for label, domain in cases:
        time_turns(
            domain, len(domain.objects)
        )  # warm the per-object caches, as a long session would
        times = sorted(time_turns(domain, args.turns))
        n_questions = len(inf.candidate_questions(domain, domain.objects[0].name))
        median = statistics.median(times) * 1e3
        p95 = times[int(0.95 * (len(times) - 1))] * 1e3
        print(f"{label:52s} {median:10.3f} {p95:8.3f}  {n_questions}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
