"""Clarify's exact belief engine (numpy only).

>>> import inference as inf
>>> domain = inf.load_domain("dishwasher")
>>> belief = inf.initial_belief(domain, inf.UserModel(beta=2.0))
>>> belief = belief.observe(inf.Correction("yellow glass cup", robot="Q3", human="Q1"))
>>> belief.best_location("red glass cup") in domain.location_ids
True
>>> ranked = inf.rank_questions(belief, inf.candidate_questions(domain, "yellow glass cup"))
>>> ranked[0].gain >= ranked[-1].gain
True
"""

from . import codec as codec
from ._errors import DomainError, EvidenceError, InferenceError, QuestionError
from .belief import Belief
from .domain import (
    Domain,
    DomainObject,
    ExplicitSpace,
    Feature,
    Leaf,
    Location,
    Split,
    Tree,
    TreeFamily,
    domain_to_json,
    load_domain,
    parse_domain,
    parse_tree,
    shipped_domain_names,
)
from .engine import initial_belief
from .evidence import (
    Acceptance,
    Answer,
    AnswerValue,
    Correction,
    Evidence,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
    UserModel,
    YesNo,
)
from .explicit import ExplicitBelief
from .family import FamilyBelief
from .person import SimulatedPerson
from .policy import (
    POLICY_NAMES,
    Always,
    EigGate,
    EntropyGate,
    Never,
    Policy,
    RandomQuestion,
    make_policy,
)
from .questions import (
    Acquisition,
    ScoredQuestion,
    candidate_questions,
    expected_information_gain,
    follow_up_questions,
    rank_questions,
)
from .simulate import Step, Trace, run_episode

__all__ = [
    "POLICY_NAMES",
    "Acceptance",
    "Acquisition",
    "Always",
    "Answer",
    "AnswerValue",
    "Belief",
    "Correction",
    "Domain",
    "DomainError",
    "DomainObject",
    "EigGate",
    "EntropyGate",
    "Evidence",
    "EvidenceError",
    "ExplicitBelief",
    "ExplicitSpace",
    "FamilyBelief",
    "Feature",
    "FeatureQuestion",
    "HypothesisQuestion",
    "InferenceError",
    "Leaf",
    "Location",
    "LocationQuestion",
    "Never",
    "Policy",
    "Question",
    "QuestionError",
    "RandomQuestion",
    "ScoredQuestion",
    "SimulatedPerson",
    "Split",
    "StateQuestion",
    "Step",
    "Trace",
    "Tree",
    "TreeFamily",
    "UserModel",
    "YesNo",
    "candidate_questions",
    "domain_to_json",
    "expected_information_gain",
    "follow_up_questions",
    "initial_belief",
    "load_domain",
    "make_policy",
    "parse_domain",
    "parse_tree",
    "rank_questions",
    "run_episode",
    "shipped_domain_names",
]
