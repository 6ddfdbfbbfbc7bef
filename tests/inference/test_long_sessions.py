"""Random long sessions through the engine: nothing raises but the engine's own errors.

Every shipped domain and a 60-object tree family domain. The session mixes corrections,
acceptances, soft and hard answers to ranked and unranked questions, and deliberately invalid
input; valid input must never raise, invalid input must raise an `InferenceError`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import inference as inf
from inference.answers import answer_values


def family_60() -> inf.Domain:
    base = inf.load_domain("dishwasher-all-trees")
    every = list(base.all_objects())
    rng = np.random.default_rng(60)
    pick = sorted(rng.choice(len(every), 60, replace=False))
    return inf.Domain(
        "family-60",
        base.features,
        base.locations,
        tuple(every[i] for i in pick),
        base.hypotheses,
        base.location_groups,
    )


DOMAINS = {name: inf.load_domain(name) for name in inf.shipped_domain_names()}
DOMAINS["family-60"] = family_60()
LONG = settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)


def invalid_input(domain, rng):
    """Something the engine must refuse with its own error."""
    obj = domain.objects[0].name
    choice = int(rng.integers(6))
    if choice == 0:
        return lambda b: b.observe(inf.Correction("no such thing", domain.location_ids[0], "Z"))
    if choice == 1:
        return lambda b: inf.rank_questions(b, [inf.StateQuestion(obj, "nowhere")])
    if choice == 2:
        bad = inf.DomainObject("odd", tuple((f.name, "plaid") for f in domain.features))
        return lambda b: b.location_distribution(bad)
    if choice == 3:
        return lambda b: inf.candidate_questions(domain, obj, kinds=("colour",))
    if choice == 4:
        q = inf.LocationQuestion(obj)
        return lambda b: b.observe(inf.Answer(q, "the moon"))
    q = inf.HypothesisQuestion(obj, (), ("Q9",), "nowhere", (obj,))
    return lambda b: inf.expected_information_gain(b, [q])


def run_session(domain, seed, turns):
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain, inf.UserModel(beta=float(rng.uniform(0.5, 4))))
    names = [o.name for o in domain.objects]
    locations = domain.location_ids
    for turn in range(turns):
        obj = names[int(rng.integers(len(names)))]
        robot = belief.best_location(obj)
        if rng.random() < 0.6:
            human = locations[int(rng.integers(len(locations)))]
            if human != robot:
                belief = belief.observe(inf.Correction(obj, robot, human))
        else:
            belief = belief.observe(inf.Acceptance(obj, robot))
        candidates = inf.candidate_questions(domain, obj, names)
        ranked = inf.rank_questions(belief, candidates)
        # mostly the ranked best, sometimes any candidate at all (possibly past the budget)
        if ranked and rng.random() < 0.8:
            question = ranked[int(rng.integers(min(3, len(ranked))))].question
        else:
            question = candidates[int(rng.integers(len(candidates)))]
        values = [*answer_values(domain, question), "unsure", None]
        if isinstance(question, inf.FeatureQuestion | inf.LocationQuestion):
            values.remove("unsure")
        if rng.random() < 0.3:
            weights = rng.dirichlet(np.ones(len(values)))
            weights = weights / weights.sum()
            answer = inf.Answer(
                question, None, soft=tuple(zip(values, weights.tolist(), strict=True))
            )
        else:
            answer = inf.Answer(question, values[int(rng.integers(len(values)))])
        belief = belief.observe(answer)
        if turn % 7 == 0:
            with pytest.raises(inf.InferenceError):
                invalid_input(domain, rng)(belief)
        bound = belief.dropped_mass_bound()
        assert 0.0 <= bound <= 1.0
        assert math.isfinite(belief.entropy()) and belief.entropy() >= -1e-9
        dist = belief.location_distribution(obj)
        assert sum(dist.values()) == pytest.approx(1.0, abs=1e-9)
    return belief


@pytest.mark.parametrize("name", sorted(DOMAINS))
@LONG
@given(seed=st.integers(0, 2**32 - 1))
def test_random_long_sessions_raise_only_engine_errors(name, seed):
    turns = 60 if name != "family-60" else 40
    belief = run_session(DOMAINS[name], seed, turns)
    if isinstance(belief, inf.FamilyBelief):
        assert belief.mixture_size() >= len(belief.blocks)
