"""Invariants that must hold for any evidence (property-based, with hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import inference as inf
from inference.latent import LocationOf
from tests.conftest import small_domain
from tests.inference.test_bruteforce import random_evidence

DOMAINS = {
    "explicit": inf.load_domain("dishwasher"),
    "family": small_domain(n_values=(2, 3, 2), n_locations=3, max_features=2),
    "laundry": inf.load_domain("laundry"),
}
COMMON = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def as_vector(belief):
    if isinstance(belief, inf.ExplicitBelief):
        return belief.posterior_array
    return np.concatenate(
        [
            belief.subset_posterior_array,
            *(belief.predict(LocationOf(o)) for o in belief.domain.objects),
        ]
    )


@pytest.mark.parametrize("name", DOMAINS)
@COMMON
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 8))
def test_posterior_is_a_distribution(name, seed, n):
    domain = DOMAINS[name]
    belief = inf.initial_belief(domain).observe_all(
        random_evidence(domain, np.random.default_rng(seed), n)
    )
    p = (
        belief.posterior_array
        if isinstance(belief, inf.ExplicitBelief)
        else belief.subset_posterior_array
    )
    assert np.all(p >= 0) and p.sum() == pytest.approx(1.0, abs=1e-12)
    for obj in domain.objects[:3]:
        dist = belief.location_distribution(obj)
        assert sum(dist.values()) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("name", DOMAINS)
@COMMON
@given(seed=st.integers(0, 2**32 - 1))
def test_independent_evidence_commutes(name, seed):
    domain = DOMAINS[name]
    rng = np.random.default_rng(seed)
    evidence = random_evidence(domain, rng, 5)
    order = rng.permutation(len(evidence))
    a = inf.initial_belief(domain).observe_all(evidence)
    b = inf.initial_belief(domain).observe_all([evidence[i] for i in order])
    np.testing.assert_allclose(as_vector(a), as_vector(b), atol=1e-9)


@pytest.mark.parametrize("name", DOMAINS)
@COMMON
@given(seed=st.integers(0, 2**32 - 1), shift=st.floats(-50, 50))
def test_flat_likelihood_changes_nothing(name, seed, shift):
    domain = DOMAINS[name]
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain).observe_all(random_evidence(domain, rng, 3))
    obj = domain.objects[int(rng.integers(len(domain.objects)))]
    flat = belief.update(LocationOf(obj), np.full(len(domain.locations), shift))
    np.testing.assert_allclose(as_vector(flat), as_vector(belief), atol=1e-12)
    q = inf.StateQuestion(obj.name, domain.location_ids[0])
    same = belief.observe(inf.Answer(q, None, soft=(("yes", 0.5), ("no", 0.5))))
    np.testing.assert_allclose(as_vector(same), as_vector(belief), atol=1e-12)


@pytest.mark.parametrize("name", DOMAINS)
@COMMON
@given(seed=st.integers(0, 2**32 - 1))
def test_information_gain_between_zero_and_entropy(name, seed):
    domain = DOMAINS[name]
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain).observe_all(random_evidence(domain, rng, 4))
    obj = domain.objects[int(rng.integers(len(domain.objects)))].name
    gains = inf.expected_information_gain(belief, inf.candidate_questions(domain, obj))
    assert np.all(gains >= 0)
    assert np.all(gains <= belief.entropy() + 1e-9)


@pytest.mark.parametrize("name", DOMAINS)
@COMMON
@given(seed=st.integers(0, 2**32 - 1))
def test_one_answer_never_makes_a_hypothesis_certain(name, seed):
    domain = DOMAINS[name]
    rng = np.random.default_rng(seed)
    belief = inf.initial_belief(domain)
    answer = random_evidence(domain, rng, 1, kinds=("answer",))[0]
    after = belief.observe(answer)
    p = (
        after.posterior_array
        if isinstance(after, inf.ExplicitBelief)
        else after.subset_posterior_array
    )
    assert np.all(p > 0) and np.all(p < 1)
