"""The tree family's budget for hypothesis answers: exact within it, a computed bound past it.

Both regimes are checked against the same family enumerated tree by tree (the explicit engine,
itself checked against the from-scratch reference in test_bruteforce.py).
"""

from __future__ import annotations

import numpy as np
import pytest

import inference as inf
from inference import _mixture
from inference.family import enumerate_family_trees
from tests.conftest import small_domain
from tests.inference.test_bruteforce import TOL, random_evidence

DOMAIN = small_domain(n_values=(2, 2, 2), n_locations=3, max_features=3)
ENUMERATED = enumerate_family_trees(DOMAIN)


def hypothesis_answers(domain, rng, n):
    names = [o.name for o in domain.objects]
    out = []
    for _ in range(n):
        obj = names[rng.integers(len(names))]
        qs = [q for q in inf.candidate_questions(domain, obj) if q.kind == "hypothesis"]
        q = qs[rng.integers(len(qs))]
        out.append(inf.Answer(q, ["yes", "no"][rng.integers(2)]))
    return out


def max_differences(family, explicit):
    """Largest gap over subset posteriors and every object's location distribution."""
    by_subset: dict[str, float] = {}
    for name, p in explicit.posterior().items():
        key = name.split(":")[0]
        by_subset[key] = by_subset.get(key, 0.0) + p
    fam = family.subset_posterior()
    gap = max(abs(fam[k] - by_subset[k]) for k in fam)
    for obj in DOMAIN.all_objects():
        a = np.asarray(list(family.location_distribution(obj).values()))
        b = np.asarray(list(explicit.location_distribution(obj).values()))
        gap = max(gap, float(np.abs(a - b).max()))
    return gap


@pytest.mark.parametrize("seed", range(4))
def test_long_answer_sequences_stay_exact_within_the_budget(seed):
    """Any answers to the questions the ranking offers: the engine stays exact."""
    rng = np.random.default_rng(300 + seed)
    model = inf.UserModel(beta=1.5, alpha=0.7, epsilon=0.15)
    family = inf.initial_belief(DOMAIN, model)
    explicit = inf.initial_belief(ENUMERATED, model)
    names = [o.name for o in DOMAIN.objects]
    hypothesis_answers = 0
    for step in range(24):
        if step % 3 == 0:
            evidence = random_evidence(DOMAIN, rng, 1, kinds=("correction", "acceptance"))[0]
        else:
            obj = names[rng.integers(len(names))]
            offered = [
                s.question
                for s in inf.rank_questions(
                    family, inf.candidate_questions(DOMAIN, obj, kinds=("hypothesis",))
                )
            ]
            if not offered:
                continue
            evidence = inf.Answer(offered[rng.integers(len(offered))], ["yes", "no"][step % 2])
            hypothesis_answers += 1
        family, explicit = family.observe(evidence), explicit.observe(evidence)
    assert hypothesis_answers >= 12  # the old engine gave up after about 12 on a big domain
    assert family.dropped_mass_bound() == 0.0
    assert family.mixture_size() > len(family.blocks)  # the answers really couple leaves
    assert max_differences(family, explicit) < TOL
    assert family.entropy() == pytest.approx(explicit.entropy(), abs=TOL)


@pytest.mark.parametrize("seed", range(6))
def test_past_the_budget_the_reported_bound_holds(monkeypatch, seed):
    monkeypatch.setattr(_mixture, "MAX_COMPONENTS", 6)
    rng = np.random.default_rng(400 + seed)
    model = inf.UserModel(beta=1.5, alpha=0.7, epsilon=0.15)
    evidence = hypothesis_answers(DOMAIN, rng, 8) + random_evidence(DOMAIN, rng, 6)
    family = inf.initial_belief(DOMAIN, model)
    explicit = inf.initial_belief(ENUMERATED, model)
    saw_drop = False
    for item in evidence:
        family, explicit = family.observe(item), explicit.observe(item)
        bound = family.dropped_mass_bound()
        assert 0.0 <= bound <= 1.0
        assert all(b.size <= 6 for b in family.blocks)
        gap = max_differences(family, explicit)
        assert gap <= bound + 1e-12, (gap, bound)
        if bound == 0.0:
            assert gap < TOL
        saw_drop |= bound > 0
    assert saw_drop


def test_the_ranking_offers_only_answers_within_the_budget(monkeypatch):
    monkeypatch.setattr(_mixture, "MAX_COMPONENTS", 6)
    belief = inf.initial_belief(DOMAIN)
    rng = np.random.default_rng(7)
    names = [o.name for o in DOMAIN.objects]
    for _ in range(30):
        obj = names[rng.integers(len(names))]
        ranked = inf.rank_questions(belief, inf.candidate_questions(DOMAIN, obj))
        hypothesis = [s.question for s in ranked if s.question.kind == "hypothesis"]
        if not hypothesis:
            break
        belief = belief.observe(inf.Answer(hypothesis[0], "no"))
        assert belief.dropped_mass_bound() == 0.0
    else:
        pytest.fail("the ranking never ran out of absorbable hypothesis questions")
    # Answering an unoffered question anyway is absorbed approximately, with its bound.
    offered = {s.question for s in inf.rank_questions(belief, inf.candidate_questions(DOMAIN, obj))}
    refused = [q for q in inf.candidate_questions(DOMAIN, obj) if q not in offered]
    assert refused and all(q.kind == "hypothesis" for q in refused)
    after = belief.observe(inf.Answer(refused[0], "yes"))
    assert 0.0 < after.dropped_mass_bound() <= 1.0
    assert sum(after.location_distribution(names[0]).values()) == pytest.approx(1.0, abs=1e-12)
