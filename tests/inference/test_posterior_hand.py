"""Posteriors computed by hand for tiny cases (pgmpy style: known answers first)."""

from __future__ import annotations

import math

import pytest

import inference as inf


def test_prior_is_uniform(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain)
    assert belief.posterior() == pytest.approx({"by colour": 0.5, "by material": 0.5}, abs=1e-15)


def test_correction_bradley_terry(two_tree_domain):
    # 'by colour' puts red glass at A, 'by material' at B. Moving it from B to A:
    # P(S_h > S_r | colour) = e^2 / (e^2 + e^0); P(... | material) = e^0 / (e^0 + e^2).
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(beta=2.0))
    post = belief.observe(inf.Correction("red glass", robot="B", human="A")).posterior()
    expected = math.exp(2) / (math.exp(2) + 1)  # 0.8807970779778823
    assert post["by colour"] == pytest.approx(0.8807970779778823, abs=1e-12)
    assert post["by colour"] == pytest.approx(expected, abs=1e-15)


def test_correction_to_a_third_place_is_neutral_for_trees_that_put_it_elsewhere(two_tree_domain):
    # Robot at C, human moves to A: colour gets e^2/(e^2+1), material (B) gets 1/2.
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(beta=2.0))
    post = belief.observe(inf.Correction("red glass", robot="C", human="A")).posterior()
    a, b = math.exp(2) / (math.exp(2) + 1), 0.5
    assert post["by colour"] == pytest.approx(a / (a + b), abs=1e-12)


def test_acceptance_boltzmann(two_tree_domain):
    # Kept at A: colour e^2 / (e^2 + 3); material 1 / (e^2 + 3).
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(beta=2.0))
    post = belief.observe(inf.Acceptance("red glass", "A")).posterior()
    assert post["by colour"] == pytest.approx(math.exp(2) / (math.exp(2) + 1), abs=1e-12)


@pytest.mark.parametrize(
    ("mode", "expected"), [("normalized", 0.8 / (0.8 + 0.2 / 3)), ("paper", 0.8)]
)
def test_feature_answer(two_tree_domain, mode, expected):
    model = inf.UserModel(alpha=0.8, feature_likelihood=mode)
    belief = inf.initial_belief(two_tree_domain, model)
    q = inf.FeatureQuestion("red glass", ("color", "material"))
    post = belief.observe(inf.Answer(q, frozenset({"color"}))).posterior()
    assert post["by colour"] == pytest.approx(expected, abs=1e-12)


def test_state_answer_with_noise(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(epsilon=0.1))
    q = inf.StateQuestion("blue glass", "B")
    # both trees put blue glass at B: a "no" is equally likely under both.
    assert belief.observe(inf.Answer(q, "no")).posterior()["by colour"] == pytest.approx(0.5)
    q2 = inf.StateQuestion("red glass", "A")
    post = belief.observe(inf.Answer(q2, "yes")).posterior()
    assert post["by colour"] == pytest.approx(0.9, abs=1e-12)


def test_hypothesis_answer(two_tree_domain):
    q = inf.HypothesisQuestion(
        "red glass", (("material", "glass"),), ("B",), "right", ("red glass", "blue glass")
    )
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(epsilon=0.2))
    post = belief.observe(inf.Answer(q, "yes")).posterior()
    assert post["by material"] == pytest.approx(0.8, abs=1e-12)
    assert belief.observe(inf.Answer(q, "unsure")).posterior() == belief.posterior()


def test_soft_answer_mixes_likelihoods(two_tree_domain):
    q = inf.StateQuestion("red glass", "A")
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(epsilon=0.1))
    soft = inf.Answer(q, "yes", soft=(("yes", 0.7), ("no", 0.2), (None, 0.1)))
    # lik(colour) = .7*.9 + .2*.1 + .1*.5 = .70 ; lik(material) = .7*.1 + .2*.9 + .1*.5 = .30
    assert belief.observe(soft).posterior()["by colour"] == pytest.approx(0.70, abs=1e-12)


def test_best_location_ties_go_first(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain)
    # red glass: colour says A, material says B, equal weight: first in domain order.
    assert belief.best_location("red glass") == "A"
    assert belief.observe(inf.Correction("red glass", "A", "B")).best_location("red glass") == "B"


def test_information_gain_by_hand(two_tree_domain):
    # Uniform over two trees; a noiseless-ish state question that splits them: the gain is
    # H(p_yes) - H(eps) with p_yes = 0.5, i.e. log 2 - h(0.1).
    belief = inf.initial_belief(two_tree_domain, inf.UserModel(epsilon=0.1))
    q = inf.StateQuestion("red glass", "A")
    gain = inf.expected_information_gain(belief, [q])[0]
    h = -(0.1 * math.log(0.1) + 0.9 * math.log(0.9))
    assert gain == pytest.approx(math.log(2) - h, abs=1e-12)
