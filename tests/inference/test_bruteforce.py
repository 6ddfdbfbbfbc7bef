"""Both engines against brute-force enumeration, straight from the definitions, to 1e-9."""

from __future__ import annotations

import math
from itertools import product

import numpy as np
import pytest

import inference as inf
from inference.family import enumerate_family_trees
from inference.latent import RelevantFeatures
from tests.conftest import small_domain

TOL = 1e-9


# ------------------------------------------------------------ the reference, written from scratch


def reward(tree, domain, state):
    return sum(tree.location_of(domain.object(name)) == loc for name, loc in state.items())


def reference_likelihood(tree, domain, model, evidence, placed):
    """P(evidence | tree) from the model's definitions, one tree at a time."""
    beta = model.beta
    if isinstance(evidence, inf.Correction):
        s_r = {**placed, evidence.object: evidence.robot}
        s_h = {**placed, evidence.object: evidence.human}
        a, b = beta * reward(tree, domain, s_h), beta * reward(tree, domain, s_r)
        return math.exp(a) / (math.exp(a) + math.exp(b))
    if isinstance(evidence, inf.Acceptance):
        obj = domain.object(evidence.object)
        num = math.exp(beta * (tree.location_of(obj) == evidence.location))
        return num / sum(
            math.exp(beta * (tree.location_of(obj) == loc)) for loc in domain.location_ids
        )
    q = evidence.question
    answers = answer_space(domain, q)

    def lik(value):
        obj = domain.object(q.object)
        eps = model.epsilon
        if isinstance(q, inf.FeatureQuestion):
            truth = tree.relevant_features(obj) & frozenset(q.features)
            if value == truth:
                return model.alpha
            return (1 - model.alpha) / (len(answers) - 1)
        if isinstance(q, inf.LocationQuestion):
            loc = tree.location_of(obj)
            return 1 - eps if value == loc else eps / (len(domain.locations) - 1)
        if isinstance(q, inf.StateQuestion):
            truth = tree.location_of(obj) == q.location
        else:
            truth = all(tree.location_of(domain.object(n)) in q.locations for n in q.covers)
        return 1 - eps if (value == "yes") == truth else eps

    def lik_or_void(value):
        if value is None or value == "unsure":
            return sum(lik(a) for a in answers) / len(answers)
        return lik(value)

    if evidence.soft:
        return sum(p * lik_or_void(v) for v, p in evidence.soft)
    return lik_or_void(evidence.value)


def answer_space(domain, q):
    if isinstance(q, inf.FeatureQuestion):
        return [
            frozenset(f for i, f in enumerate(q.features) if m >> i & 1)
            for m in range(1 << len(q.features))
        ]
    if isinstance(q, inf.LocationQuestion):
        return list(domain.location_ids)
    return ["yes", "no"]


def reference_posterior(domain, model, evidence_list):
    trees = domain.hypotheses.trees
    prior = np.asarray([t.prior for t in trees], dtype=np.float64)
    logp = np.log(prior / prior.sum())
    placed: dict[str, str] = {}
    for ev in evidence_list:
        logp = logp + np.log([reference_likelihood(t, domain, model, ev, placed) for t in trees])
        if isinstance(ev, inf.Correction):
            placed[ev.object] = ev.human
        elif isinstance(ev, inf.Acceptance):
            placed[ev.object] = ev.location
    p = np.exp(logp - np.logaddexp.reduce(logp))
    return p / p.sum()


def entropy(p):
    p = p[p > 0]
    return float(-(p * np.log(p)).sum())


def reference_gain(domain, model, posterior, question):
    """H(theta) - E_a H(theta | a), enumerating answers."""
    trees = domain.hypotheses.trees
    total = 0.0
    for value in answer_space(domain, question):
        ev = inf.Answer(question, value)
        lik = np.asarray([reference_likelihood(t, domain, model, ev, {}) for t in trees])
        joint = posterior * lik
        p_a = joint.sum()
        if p_a > 0:
            total += p_a * entropy(joint / p_a)
    return entropy(posterior) - total


# ------------------------------------------------------------ random evidence


def random_evidence(domain, rng, n, kinds=("correction", "acceptance", "answer", "soft")):
    out = []
    names = [o.name for o in domain.objects]
    locs = domain.location_ids
    for _ in range(n):
        kind = kinds[rng.integers(len(kinds))]
        obj = names[rng.integers(len(names))]
        if kind == "correction":
            r, h = rng.choice(len(locs), size=2, replace=False)
            out.append(inf.Correction(obj, locs[r], locs[h]))
        elif kind == "acceptance":
            out.append(inf.Acceptance(obj, locs[rng.integers(len(locs))]))
        else:
            scene = list(rng.choice(names, size=min(4, len(names)), replace=False))
            qs = inf.candidate_questions(domain, obj, scene)
            q = qs[rng.integers(len(qs))]
            space = answer_space(domain, q)
            if kind == "answer":
                out.append(inf.Answer(q, space[rng.integers(len(space))]))
            else:
                weights = rng.dirichlet(np.ones(len(space) + 1))
                soft = tuple(zip([*space, None], (float(w) for w in weights), strict=True))
                total = sum(p for _, p in soft)
                soft = tuple((v, p / total) for v, p in soft)
                out.append(inf.Answer(q, None, soft=soft))
    return out


SMALL_FAMILIES = [
    {"n_values": (2, 2), "n_locations": 2},
    {"n_values": (2, 3), "n_locations": 3, "max_features": 2},
    {"n_values": (2, 2, 2), "n_locations": 2, "max_features": 2},
    {"n_values": (2, 2, 2), "n_locations": 2, "max_features": 3},
    {"n_values": (2, 2, 2), "n_locations": 3, "max_features": 2, "prior": "simpler-first"},
]


@pytest.fixture(params=range(len(SMALL_FAMILIES)), ids=lambda i: f"family{i}")
def family_pair(request):
    domain = small_domain(**SMALL_FAMILIES[request.param])
    return domain, enumerate_family_trees(domain)


@pytest.mark.parametrize("seed", range(6))
def test_explicit_engine_matches_reference(seed):
    domain = enumerate_family_trees(small_domain(n_values=(2, 3), n_locations=3, max_features=2))
    rng = np.random.default_rng(seed)
    model = inf.UserModel(beta=float(rng.uniform(0.5, 3)), alpha=0.75, epsilon=0.15)
    evidence = random_evidence(domain, rng, 8)
    belief = inf.initial_belief(domain, model).observe_all(evidence)
    expected = reference_posterior(domain, model, evidence)
    np.testing.assert_allclose(belief.posterior_array, expected, atol=TOL, rtol=0)
    assert belief.entropy() == pytest.approx(entropy(expected), abs=TOL)


@pytest.mark.parametrize("seed", range(4))
def test_family_engine_matches_enumeration(family_pair, seed):
    domain, enumerated = family_pair
    rng = np.random.default_rng(100 + seed)
    model = inf.UserModel(beta=float(rng.uniform(0.5, 3)), alpha=0.7, epsilon=0.2)
    evidence = random_evidence(domain, rng, 7)
    family = inf.initial_belief(domain, model).observe_all(evidence)
    explicit = inf.initial_belief(enumerated, model).observe_all(evidence)
    np.testing.assert_allclose(
        explicit.posterior_array, reference_posterior(enumerated, model, evidence), atol=TOL
    )
    # subset posterior
    by_subset: dict[str, float] = {}
    for name, p in explicit.posterior().items():
        key = name.split(":")[0]
        by_subset[key] = by_subset.get(key, 0.0) + p
    assert family.subset_posterior() == pytest.approx(by_subset, abs=TOL)
    assert family.entropy() == pytest.approx(explicit.entropy(), abs=TOL)
    for obj in domain.all_objects():
        np.testing.assert_allclose(
            list(family.location_distribution(obj).values()),
            list(explicit.location_distribution(obj).values()),
            atol=TOL,
        )
        np.testing.assert_allclose(
            family.predict(RelevantFeatures(obj)), explicit.predict(RelevantFeatures(obj)), atol=TOL
        )


@pytest.mark.parametrize("seed", range(3))
def test_information_gain_matches_enumeration(family_pair, seed):
    domain, enumerated = family_pair
    rng = np.random.default_rng(200 + seed)
    model = inf.UserModel(beta=2.0, alpha=0.8, epsilon=0.1)
    evidence = random_evidence(domain, rng, 5)
    family = inf.initial_belief(domain, model).observe_all(evidence)
    explicit = inf.initial_belief(enumerated, model).observe_all(evidence)
    for obj in [o.name for o in domain.objects][:3]:
        questions = inf.candidate_questions(domain, obj)
        fast_family = inf.expected_information_gain(family, questions)
        fast_explicit = inf.expected_information_gain(explicit, questions)
        slow = [reference_gain(enumerated, model, explicit.posterior_array, q) for q in questions]
        np.testing.assert_allclose(fast_explicit, slow, atol=TOL)
        np.testing.assert_allclose(fast_family, slow, atol=TOL)


def test_the_issue_example_domain_loads_and_updates():
    domain = inf.parse_domain(
        {
            "name": "dishwasher",
            "features": {
                "color": ["yellow", "red", "purple"],
                "material": ["glass", "ceramic"],
                "type": ["cup", "bowl"],
            },
            "locations": [
                {"id": "Q1", "label": "top rack, left"},
                {"id": "Q2", "label": "top rack, right"},
                {"id": "Q3", "label": "bottom rack, left"},
                {"id": "Q4", "label": "bottom rack, right"},
            ],
            "objects": [
                {
                    "name": "yellow glass cup",
                    "features": {"color": "yellow", "material": "glass", "type": "cup"},
                }
            ],
            "hypotheses": {
                "trees": [
                    {
                        "name": "material",
                        "tree": {
                            "feature": "material",
                            "branches": {"glass": "Q1", "ceramic": "Q3"},
                            "default": "Q1",
                        },
                    },
                    {
                        "name": "color + type",
                        "tree": {
                            "feature": "color",
                            "default": "Q1",
                            "branches": {
                                "yellow": {
                                    "feature": "type",
                                    "branches": {"cup": "Q2"},
                                    "default": "Q1",
                                },
                                "red": {
                                    "feature": "type",
                                    "branches": {"cup": "Q1"},
                                    "default": "Q1",
                                },
                            },
                        },
                    },
                ]
            },
        }
    )
    belief = inf.initial_belief(domain).observe(inf.Correction("yellow glass cup", "Q1", "Q2"))
    post = belief.posterior()
    assert post["color + type"] == pytest.approx(math.exp(2) / (math.exp(2) + 1), abs=1e-12)
    q = inf.FeatureQuestion("yellow glass cup", ("color", "material", "type"))
    tree = domain.hypotheses.trees[1]
    assert tree.relevant_features(domain.object("yellow glass cup")) == {"color", "type"}
    assert inf.expected_information_gain(belief, [q])[0] > 0


def test_family_is_exact_on_the_real_dishwasher_size():
    """10^140 trees: the marginalised engine still gives a proper, finite posterior."""
    domain = inf.load_domain("dishwasher-all-trees")
    belief = inf.initial_belief(domain)
    assert belief.log_hypothesis_count() / math.log(10) > 140
    for obj in ["yellow glass cup", "red ceramic bowl", "blue glass mug"]:
        belief = belief.observe(inf.Correction(obj, "Q4", "Q1"))
    post = np.asarray(list(belief.subset_posterior().values()))
    assert post.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.isfinite(belief.entropy())
    dist = belief.location_distribution("yellow glass cup")
    assert sum(dist.values()) == pytest.approx(1.0, abs=1e-12)
    assert max(dist, key=dist.__getitem__) == "Q1"


def test_many_corrections_do_not_underflow(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(beta=5.0))
    for _ in range(2000):
        belief = belief.observe(inf.Correction("red glass", "B", "A"))
    post = belief.posterior()
    assert post["by colour"] == 1.0 and math.isfinite(belief.log_posterior[1])
    assert belief.log_posterior[1] == pytest.approx(2000 * (-5.0) + 0.0, rel=1e-6)


def test_product_helper_is_a_real_cartesian_product():
    # guard against the enumeration helper silently shrinking the space
    domain = small_domain(n_values=(2, 2), n_locations=2)
    assert len(enumerate_family_trees(domain).hypotheses.trees) == 2 * 2 + 2 * 2 + 2**4
    assert len(list(product(range(2), repeat=4))) == 16
