"""What the robot can observe and ask: corrections, acceptances, questions and their answers.

All of these are small frozen values. The belief engines turn each one into a likelihood over one
latent quantity of a hypothesis (where it puts an object, which features it tests for an object,
whether it sends a group of objects to a set of locations); `UserModel` holds the noise parameters
of that translation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from ._errors import EvidenceError

YesNo = Literal["yes", "no", "unsure"]
FeatureLikelihood = Literal["paper", "normalized"]
YES_NO_VALUES: tuple[YesNo, ...] = ("yes", "no", "unsure")


@dataclass(frozen=True, slots=True)
class UserModel:
    """How a person's corrections and answers depend on their true preference.

    beta: Boltzmann rationality of placements (Bradley-Terry corrections, acceptances).
    alpha: probability that a feature answer names exactly the relevant features.
    epsilon: probability that a yes/no or location answer is wrong.
    feature_likelihood: 'normalized' spreads 1 - alpha over the other possible answers (a proper
        distribution, needed for information gain); 'paper' uses 1 - alpha for each, as the seed
        paper writes it.
    """

    beta: float = 2.0
    alpha: float = 0.8
    epsilon: float = 0.1
    feature_likelihood: FeatureLikelihood = "normalized"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise EvidenceError(f"beta must be a finite number >= 0, got {self.beta!r}")
        if not 0 < self.alpha < 1:
            raise EvidenceError(f"alpha must lie strictly between 0 and 1, got {self.alpha!r}")
        if not 0 < self.epsilon < 0.5:
            raise EvidenceError(
                f"epsilon must lie strictly between 0 and 0.5, got {self.epsilon!r}"
            )
        if self.feature_likelihood not in ("paper", "normalized"):
            raise EvidenceError(
                "feature_likelihood must be 'paper' or 'normalized', "
                f"got {self.feature_likelihood!r}"
            )


# ---------------------------------------------------------------- observations of placements


@dataclass(frozen=True, slots=True)
class Correction:
    """The robot put `object` at `robot`; the person moved it to `human`."""

    object: str
    robot: str
    human: str

    def __post_init__(self) -> None:
        if self.robot == self.human:
            raise EvidenceError(
                f"a correction must move {self.object!r} somewhere else, but robot and human "
                f"locations are both {self.robot!r}; use Acceptance for a placement left alone"
            )


@dataclass(frozen=True, slots=True)
class Acceptance:
    """The person left `object` where the robot put it."""

    object: str
    location: str


# ---------------------------------------------------------------- questions


@dataclass(frozen=True, slots=True)
class FeatureQuestion:
    """'Which of these features mattered for where `object` goes?'"""

    object: str
    features: tuple[str, ...]

    @property
    def kind(self) -> str:
        return "feature"


@dataclass(frozen=True, slots=True)
class HypothesisQuestion:
    """'Do <condition> items go to <target>?' about the scene objects the condition covers."""

    object: str
    condition: tuple[tuple[str, str], ...]
    locations: tuple[str, ...]
    target: str
    covers: tuple[str, ...]

    @property
    def kind(self) -> str:
        return "hypothesis"


@dataclass(frozen=True, slots=True)
class StateQuestion:
    """'Is `object` placed correctly at `location`?'"""

    object: str
    location: str

    @property
    def kind(self) -> str:
        return "state"


@dataclass(frozen=True, slots=True)
class LocationQuestion:
    """'Where should `object` go?'"""

    object: str

    @property
    def kind(self) -> str:
        return "location"


Question = FeatureQuestion | HypothesisQuestion | StateQuestion | LocationQuestion

# A feature answer is a frozenset of feature names; yes/no questions take a YesNo; a location
# question takes a location id.
AnswerValue = frozenset[str] | str


@dataclass(frozen=True, slots=True)
class Answer:
    """The person's answer to `question`.

    `value` is the answer read with certainty. `soft`, when given, is a distribution over answer
    values (a parser's probabilities) and replaces `value`: the likelihood of a hypothesis is then
    sum_a soft(a) P(a | hypothesis). Mass on the key `None` means "unclear" and carries no evidence.
    """

    question: Question
    value: AnswerValue | None
    soft: tuple[tuple[AnswerValue | None, float], ...] = ()

    def __post_init__(self) -> None:
        if self.soft:
            total = 0.0
            for _, p in self.soft:
                if not (math.isfinite(p) and p >= 0):
                    raise EvidenceError(f"soft answer probabilities must be >= 0, got {p!r}")
                total += p
            if abs(total - 1.0) > 1e-6:
                raise EvidenceError(f"soft answer probabilities must sum to 1, got {total!r}")
        q = self.question
        for value in [self.value, *(v for v, _ in self.soft)]:
            if value is None:
                continue
            if isinstance(q, FeatureQuestion):
                if not isinstance(value, frozenset):
                    raise EvidenceError(
                        f"a feature answer must be a set of feature names, got {value!r}"
                    )
                extra = value - set(q.features)
                if extra:
                    raise EvidenceError(
                        f"feature answer names {sorted(extra)}, which the "
                        f"question did not offer ({list(q.features)})"
                    )
            elif isinstance(q, HypothesisQuestion | StateQuestion):
                if value not in YES_NO_VALUES:
                    raise EvidenceError(f"answer must be one of {YES_NO_VALUES}, got {value!r}")
            elif not isinstance(value, str):
                raise EvidenceError(f"a location answer must be a location id, got {value!r}")


Evidence = Correction | Acceptance | Answer
