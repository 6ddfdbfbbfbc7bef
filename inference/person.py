"""A simulated person who holds one tree as their preference and reacts to the robot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .domain import Domain, DomainObject, Tree
from .evidence import (
    Acceptance,
    Answer,
    AnswerValue,
    Correction,
    FeatureQuestion,
    HypothesisQuestion,
    LocationQuestion,
    Question,
    StateQuestion,
)


@dataclass(frozen=True, slots=True)
class SimulatedPerson:
    """Truthful and tireless by default; each kind of human noise can be switched on.

    correction_beta: None places every object exactly where the tree says; a number makes the
        person Boltzmann-rational over locations with that beta.
    skip_correction: probability of leaving a wrong placement alone.
    wrong_answer: probability that an answer is wrong (a uniformly drawn wrong answer).
    dont_know: probability of answering "I don't know".
    """

    tree: Tree
    correction_beta: float | None = None
    skip_correction: float = 0.0
    wrong_answer: float = 0.0
    dont_know: float = 0.0

    def __post_init__(self) -> None:
        for name in ("skip_correction", "wrong_answer", "dont_know"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")

    def preferred_location(self, obj: DomainObject) -> str:
        return self.tree.location_of(obj)

    def react(
        self, domain: Domain, obj: DomainObject, robot: str, rng: np.random.Generator
    ) -> Correction | Acceptance:
        wanted = self.preferred_location(obj)
        if self.correction_beta is not None:
            ids = domain.location_ids
            logits = np.where(np.asarray(ids) == wanted, self.correction_beta, 0.0)
            p = np.exp(logits - logits.max())
            wanted = ids[int(rng.choice(len(ids), p=p / p.sum()))]
        if wanted == robot or (self.skip_correction and rng.random() < self.skip_correction):
            return Acceptance(obj.name, robot)
        return Correction(obj.name, robot, wanted)

    def truthful_value(self, domain: Domain, question: Question) -> AnswerValue:
        obj = domain.object(question.object)
        if isinstance(question, FeatureQuestion):
            return self.tree.relevant_features(obj) & frozenset(question.features)
        if isinstance(question, HypothesisQuestion):
            inside = all(
                self.tree.location_of(domain.object(n)) in question.locations
                for n in question.covers
            )
            return "yes" if inside else "no"
        if isinstance(question, StateQuestion):
            return "yes" if self.tree.location_of(obj) == question.location else "no"
        return self.tree.location_of(obj)

    def answer(self, domain: Domain, question: Question, rng: np.random.Generator) -> Answer:
        truth = self.truthful_value(domain, question)
        if self.dont_know and rng.random() < self.dont_know:
            return Answer(
                question,
                None if isinstance(question, FeatureQuestion | LocationQuestion) else "unsure",
            )
        if self.wrong_answer and rng.random() < self.wrong_answer:
            options = _answer_options(domain, question)
            wrong = [o for o in options if o != truth]
            return Answer(question, wrong[int(rng.integers(len(wrong)))])
        return Answer(question, truth)


def _answer_options(domain: Domain, question: Question) -> list[AnswerValue]:
    if isinstance(question, FeatureQuestion):
        offered = question.features
        return [
            frozenset(f for i, f in enumerate(offered) if m >> i & 1)
            for m in range(1 << len(offered))
        ]
    if isinstance(question, LocationQuestion):
        return list(domain.location_ids)
    return ["yes", "no"]
