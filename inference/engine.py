"""Pick the belief engine that fits a domain's hypothesis space."""

from __future__ import annotations

from .belief import Belief
from .domain import Domain, ExplicitSpace
from .evidence import UserModel
from .explicit import ExplicitBelief
from .family import FamilyBelief


def initial_belief(domain: Domain, user_model: UserModel | None = None) -> Belief:
    """The prior belief: explicit trees get one weight each, the tree family is marginalised."""
    model = user_model or UserModel()
    if isinstance(domain.hypotheses, ExplicitSpace):
        return ExplicitBelief(domain, model)
    return FamilyBelief(domain, model)
