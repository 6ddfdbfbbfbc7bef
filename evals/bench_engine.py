"""Per-turn time of the belief engine, and long sessions on the tree family.

    python -m evals.bench_engine [--turns N] [--session-answers N]

A turn is what the robot does per object: propose a location (`best_location`), observe the
person's correction, and rank every candidate question about the object. Each part and the whole
turn are reported as median and 99th percentile, for the seed-sized dishwasher (6 trees), 10^3 and
10^5 random explicit trees over the same features, 10^3 random trees over 105 objects (the seed
prototype comparison's size), and the `all-trees` family at 8 and at 245 objects.

Then a session on the 245-object family: each turn the person (holding a two-feature tree)
corrects or accepts, and answers the best-ranked question truthfully. `observe` there includes
computing the posterior and its entropy, as the service does after every event. The session also
reports the engine's mixture size and `dropped_mass_bound` (0 = exact). A second session offers
only hypothesis questions (the ranking stops offering them once no answer fits the budget; turns
without an answerable question count, up to 4 per answer asked for). A last session answers random
hypothesis questions without asking the ranking, to show the engine past its budget.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence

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


def with_objects(domain: Domain, objects: Sequence[inf.DomainObject]) -> Domain:
    return inf.Domain(
        domain.name,
        domain.features,
        domain.locations,
        tuple(objects),
        domain.hypotheses,
        domain.location_groups,
        domain.description,
    )


def time_turns(domain: Domain, turns: int, seed: int = 0) -> dict[str, list[float]]:
    """Seconds per part of each turn: propose, observe, rank, and the whole turn."""
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain)
    names = [o.name for o in domain.objects]
    locations = domain.location_ids
    parts: dict[str, list[float]] = {"propose": [], "observe": [], "rank": [], "turn": []}
    for turn in range(turns):
        obj = names[turn % len(names)]
        t0 = time.perf_counter()
        robot = belief.best_location(obj)
        t1 = time.perf_counter()
        shift = 1 + int(rng.integers(len(locations) - 1))
        human = locations[(locations.index(robot) + shift) % len(locations)]
        correction = inf.Correction(obj, robot, human)
        t2 = time.perf_counter()
        belief = belief.observe(correction)
        t3 = time.perf_counter()
        ranked = inf.rank_questions(belief, inf.candidate_questions(domain, obj, names))
        t4 = time.perf_counter()
        if not ranked:
            raise RuntimeError("no candidate questions")
        parts["propose"].append(t1 - t0)
        parts["observe"].append(t3 - t2)
        parts["rank"].append(t4 - t3)
        parts["turn"].append((t1 - t0) + (t4 - t2))
    return parts


def median_p99(times: list[float]) -> tuple[float, float]:
    ordered = sorted(times)
    return statistics.median(ordered) * 1e3, ordered[int(0.99 * (len(ordered) - 1))] * 1e3


def family_session(
    domain: Domain,
    answers: int,
    seed: int = 0,
    use_ranking: bool = True,
    kinds: tuple[str, ...] = ("feature", "hypothesis", "state", "location"),
) -> dict[str, float]:
    """A session of `answers` answered questions; observe timed with posterior and entropy."""
    rng = np.random.default_rng(seed)
    person = inf.SimulatedPerson(
        inf.parse_tree(
            domain,
            {
                "feature": "material",
                "branches": {
                    "glass": {"feature": "type", "branches": {"cup": "Q1"}, "default": "Q2"},
                    "metal": "Q4",
                },
                "default": "Q3",
            },
        )
    )
    belief = inf.initial_belief(domain)
    names = [o.name for o in domain.objects]
    observe_times: list[float] = []
    hypothesis_answers = 0
    max_size = 0

    def observe(evidence: inf.Evidence) -> None:
        nonlocal belief
        start = time.perf_counter()
        belief = belief.observe(evidence)
        belief.entropy()
        observe_times.append(time.perf_counter() - start)

    answered = 0
    turn = 0
    while answered < answers and turn < 4 * answers:
        obj = domain.object(names[turn % len(names)])
        turn += 1
        observe(person.react(domain, obj, belief.best_location(obj), rng))
        candidates = inf.candidate_questions(domain, obj.name, names, kinds=kinds)
        if use_ranking:
            ranked = inf.rank_questions(belief, candidates)
            if not ranked:
                continue
            question = ranked[0].question
        else:
            pool = [q for q in candidates if q.kind == "hypothesis"]
            question = pool[int(rng.integers(len(pool)))]
        observe(person.answer(domain, question, rng))
        answered += 1
        hypothesis_answers += question.kind == "hypothesis"
        if isinstance(belief, inf.FamilyBelief):
            max_size = max(max_size, belief.mixture_size())
    median, p99 = median_p99(observe_times)
    return {
        "turns": turn,
        "answers": answered,
        "hypothesis_answers": hypothesis_answers,
        "observe_median_ms": median,
        "observe_p99_ms": p99,
        "observe_max_ms": max(observe_times) * 1e3,
        "max_mixture_size": max_size,
        "dropped_mass_bound": belief.dropped_mass_bound(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--turns", type=int, default=200)
    parser.add_argument("--session-answers", type=int, default=60)
    args = parser.parse_args(argv)
    dishwasher = inf.load_domain("dishwasher")
    family = inf.load_domain("dishwasher-all-trees")
    every = list(family.all_objects())
    rng = np.random.default_rng(0)
    pick = sorted(rng.choice(len(every), 105, replace=False))
    family_245 = with_objects(family, every)
    cases = [
        ("dishwasher, 6 explicit trees", dishwasher),
        ("dishwasher, 10^3 random explicit trees", random_trees(dishwasher, 1_000)),
        ("dishwasher, 10^5 random explicit trees", random_trees(dishwasher, 100_000)),
        (
            "10^3 random explicit trees, 105 objects",
            random_trees(with_objects(dishwasher, [every[i] for i in pick]), 1_000),
        ),
        ("all-trees family (K=3, ~10^147 trees), 8 objects", family),
        ("all-trees family, 245 objects", family_245),
    ]
    header = f"{'case (ms per turn: median / p99)':50s} {'turn':>15s} {'propose':>13s}"
    print(f"{header} {'observe':>13s} {'rank':>13s}  questions")
    for label, domain in cases:
        time_turns(domain, len(domain.objects))  # warm the per-object caches, as a session would
        parts = time_turns(domain, args.turns)
        n_questions = len(inf.candidate_questions(domain, domain.objects[0].name))
        cells = [
            "{:6.3f} / {:6.3f}".format(*median_p99(parts[k]))
            for k in ("turn", "propose", "observe", "rank")
        ]
        print(
            f"{label:50s} {cells[0]:>15s} {cells[1]:>13s} {cells[2]:>13s} {cells[3]:>13s}  "
            f"{n_questions}"
        )
    every_kind = ("feature", "hypothesis", "state", "location")
    for label, use_ranking, kinds in (
        ("ranked questions (the engine's budget applies)", True, every_kind),
        ("ranked hypothesis questions only (budget applies)", True, ("hypothesis",)),
        ("random hypothesis questions (past the budget)", False, every_kind),
    ):
        result = family_session(
            family_245, args.session_answers, use_ranking=use_ranking, kinds=kinds
        )
        print(
            f"family session, 245 objects, {label}: {result['answers']} answers "
            f"({result['hypothesis_answers']} hypothesis) in {result['turns']} turns; observe "
            f"median {result['observe_median_ms']:.3f} ms, p99 {result['observe_p99_ms']:.3f} ms,"
            f" max {result['observe_max_ms']:.3f} ms; largest mixture "
            f"{result['max_mixture_size']} components; dropped_mass_bound "
            f"{result['dropped_mass_bound']:.3g}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
