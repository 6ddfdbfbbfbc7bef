"""When to ask: policies that look at the belief and the ranked questions after each placement."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from .belief import Belief
from .evidence import FeatureQuestion, Question
from .questions import ScoredQuestion

Moment = Literal["correction", "acceptance"]
POLICY_NAMES = ("never", "always", "entropy", "eig", "random")


class Policy(Protocol):
    @property
    def name(self) -> str: ...

    def considers(self, belief: Belief, moment: Moment) -> bool:
        """Whether `choose` could ask now; callers skip ranking questions when it cannot."""
        ...

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        """The question to ask now, or None."""
        ...


@dataclass(frozen=True, slots=True)
class Never:
    name: str = "never"

    def considers(self, belief: Belief, moment: Moment) -> bool:
        return False

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        return None


@dataclass(frozen=True, slots=True)
class Always:
    """Ask the most informative question after every placement."""

    name: str = "always"

    def considers(self, belief: Belief, moment: Moment) -> bool:
        return True

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        return ranked[0].question if ranked else None


@dataclass(frozen=True, slots=True)
class EntropyGate:
    """The seed prototype's gate: after a correction, ask the feature question when the
    normalised entropy of the posterior is at least `threshold`."""

    threshold: float = 0.55
    name: str = "entropy"

    def __post_init__(self) -> None:
        if not 0 <= self.threshold <= 1:
            raise ValueError(f"threshold must lie in [0, 1], got {self.threshold!r}")

    def considers(self, belief: Belief, moment: Moment) -> bool:
        return moment == "correction" and belief.normalized_entropy() >= self.threshold

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        if moment != "correction" or belief.normalized_entropy() < self.threshold:
            return None
        for scored in ranked:
            if isinstance(scored.question, FeatureQuestion):
                return scored.question
        return None


@dataclass(frozen=True, slots=True)
class EigGate:
    """Ask the best question when its expected information gain (nats) exceeds `cost`."""

    cost: float = 0.1
    name: str = "eig"

    def __post_init__(self) -> None:
        if not self.cost >= 0:
            raise ValueError(f"cost must be >= 0 nats, got {self.cost!r}")

    def considers(self, belief: Belief, moment: Moment) -> bool:
        # No question can gain more than the entropy of the belief.
        return belief.entropy() > self.cost

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        if ranked and ranked[0].gain > self.cost:
            return ranked[0].question
        return None


@dataclass(frozen=True, slots=True)
class RandomQuestion:
    """Baseline: after every correction, a question drawn uniformly from the candidates."""

    name: str = "random"

    def considers(self, belief: Belief, moment: Moment) -> bool:
        return moment == "correction"

    def choose(
        self,
        belief: Belief,
        ranked: Sequence[ScoredQuestion],
        moment: Moment,
        rng: np.random.Generator,
    ) -> Question | None:
        if moment != "correction" or not ranked:
            return None
        return ranked[int(rng.integers(len(ranked)))].question


def make_policy(name: str, *, threshold: float = 0.55, cost: float = 0.1) -> Policy:
    if name == "never":
        return Never()
    if name == "always":
        return Always()
    if name == "entropy":
        return EntropyGate(threshold)
    if name == "eig":
        return EigGate(cost)
    if name == "random":
        return RandomQuestion()
    raise ValueError(f"unknown policy {name!r}; policies are {POLICY_NAMES}")
